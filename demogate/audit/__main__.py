import gc

# The imports create some 40,000 tracked objects and no garbage: collecting while they load only costs time
# (~5 ms). What they made is then frozen (the collector never walks it again) and run() turns the collector
# back on before the audit starts.
gc.disable()

from demogate.audit.cli import run  # noqa: E402

gc.freeze()
run()
