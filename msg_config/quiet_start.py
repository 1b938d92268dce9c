"""Imported first by the node modules: a SIGINT or SIGTERM that comes while a node process is
starting (the launcher blocks SIGINT until here) or still loading its imports (seconds on a
loaded machine) ends it quietly with status 0, not with a KeyboardInterrupt traceback in its
log. Only in a node process (the node module run
as ``__main__``, or an installed node script); `msg_config.node_main.run_nodes` then
installs the handlers of the running node."""
import os
import signal
import sys

NODE_MODULES = ("coord_sim.node", "coord_nn_control.node", "coord_nn_control.composed",
                "coord_nn_control.tools.fault_relay")
NODE_SCRIPTS = ("simulator", "controller", "composed", "fault_relay")


def _quit(signum, frame) -> None:
    for s in (signal.SIGINT, signal.SIGTERM):        # a second signal must not interrupt the
        signal.signal(s, signal.SIG_IGN)             # exit (the launcher repeats SIGINT)
    sys.exit(0)


def _node_process() -> bool:
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    return getattr(spec, "name", None) in NODE_MODULES or \
        os.path.basename(sys.argv[0] if sys.argv else "") in NODE_SCRIPTS


if _node_process():
    for _signal in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_signal, _quit)
    # the launcher starts nodes with SIGINT blocked (a signal in the interpreter's start-up
    # cannot be handled); one that came meanwhile is delivered here
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
