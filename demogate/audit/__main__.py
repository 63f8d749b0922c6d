import gc

# The imports allocate a few hundred thousand objects and no garbage: collecting while they load only costs
# time (~5 ms). run() freezes what they made and turns the collector back on before the audit starts.
gc.disable()

from demogate.audit.cli import run  # noqa: E402

gc.freeze()
run()
