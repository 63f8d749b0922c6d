title: demogate release report
# Episode timeline figures in the report: an int caps them (non-pass episodes first), "all" draws every one.
timeline_episodes: all
