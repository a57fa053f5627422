"""SIGUSR1 (and, for `hybridd run`, SIGHUP) ignored from the command's first moment.

`hybridd run` writes its flight recorder on SIGUSR1 once the daemon runs
(`hybridd.daemon.app`). The signal's default action is to terminate, and
the command's imports (numpy, scipy, the sub-commands) take about a second,
so a `systemctl kill -s USR1 hybridd` in the second after a (re)start would
kill the starting service. `hybridd.cli` imports this module before any
other; no hybridd command uses SIGUSR1 for anything else.
"""

import signal
import sys
import threading

if threading.current_thread() is threading.main_thread():  # only there can it be set
    signal.signal(signal.SIGUSR1, signal.SIG_IGN)
    # `hybridd run` reloads on SIGHUP (`systemctl reload`) once the daemon runs: a reload
    # asked for while it starts must not stop it (systemd takes SIGHUP's death for a clean
    # exit, and would not restart it). The other commands keep SIGHUP's default: a
    # terminal closed ends them.
    if next((a for a in sys.argv[1:] if not a.startswith("-")), None) == "run":
        signal.signal(signal.SIGHUP, signal.SIG_IGN)
