import signal
import sys

# the interrupt handlers before the imports: a Ctrl-C while they load is one line, no traceback
from .cores import install_interrupt_handlers

install_interrupt_handlers()
code = None
try:
    from .cli import main
    code = main()
except ModuleNotFoundError as exc:
    # a dependency not installed (while the modules load or in the command): one line
    from .errors import MissingDependencyError

    missing = MissingDependencyError.of(exc)
    if missing is None:
        raise
    print(f"lpvfmu: error: {missing}", file=sys.stderr)
    code = missing.exit_code
except KeyboardInterrupt as exc:
    # outside the command (its own interrupts are handled by cli.main): while the modules
    # load, or after it returned (then its outputs are written and its status stands)
    if code is None:
        print("lpvfmu: interrupted while starting", file=sys.stderr)
        code = getattr(exc, "exit_code", 130)
finally:
    # the interpreter's exit (threads joined, atexit): a late signal changes nothing
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
if code in (130, 143):
    # interrupted: exit now with the command's status. A KeyboardInterrupt that passed through
    # an exec() (dataclasses build their methods so) leaves CPython 3.11 marked as killed by
    # SIGINT, and its normal exit would end the process by SIGINT instead of status 130
    import atexit
    import os

    atexit._run_exitfuncs()           # the cleanup handlers (unpacked FMUs, temp folders)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
sys.exit(code)
