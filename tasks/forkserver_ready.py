"""Imported last by the training workers' forkserver (``training_processes.PRELOAD``).

It freezes the objects the forkserver's imports made, so that the workers forked from it do not
walk them again (nor copy their pages), and it ends the forkserver without the interpreter's
teardown once the run is gone: with torch loaded that is most of a second (the add's "interpreter
start and exit" in bench/incremental.py), and a caller reading the run's output waited for it,
the forkserver holding the same stdout. Its workers never run atexit
handlers (multiprocessing ends them with os._exit)."""

import atexit
import gc
import os

gc.freeze()
atexit.register(os._exit, 0)
