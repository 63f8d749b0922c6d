title: demogate release report
