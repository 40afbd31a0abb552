"""One local Prefect API server that the gesturedb commands of a PREFECT_HOME share.

Without PREFECT_API_URL, Prefect 3 gives every process that runs a flow a temporary API server of its own:
the process imports the server code (3-4 s) and waits for a server subprocess to start (5 s and more), and
stopping it at exit prints its services' tracebacks. Instead, the first command starts one server in the
background and records it in PREFECT_HOME/gesturedb-server/server.json (pid, port, Prefect version, Python environment);
later commands find it there, check it (the process lives, `/api/health` answers, same version) and use it.

The server keeps Prefect's default database (PREFECT_HOME/prefect.db), so flow runs (the `runs` table's
flow run ids) and task runs stay queryable with `PREFECT_API_URL=<its url> prefect flow-run ls`. It exits
by itself once no command has used it for GESTUREDB_PREFECT_SERVER_IDLE seconds (default 900): each command
leaves its pid in clients/ while it runs, and the server only counts time while none of those is alive.
Whenever anything here fails (no free port, the server does not come up in time, not a POSIX system),
`shared_api_url` returns None and the command falls back to Prefect's temporary server. Setting
GESTUREDB_PREFECT_SERVER=temporary asks for that fallback outright.
"""
from __future__ import annotations

import atexit
import contextlib
import json
import os
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

STARTUP_TIMEOUT = 60.0  # seconds a starting server may take before a command gives up on it (a loaded machine)
IDLE_SECONDS = 900.0
STATE_DIR = "gesturedb-server"
# The shared server runs the one service that records task runs from their events; the others (event
# persistence, automations) have nothing to do for gesturedb.
SERVER_ENV = {
    "PREFECT_UI_ENABLED": "false",
    "PREFECT__SERVER_EPHEMERAL": "1",  # only the services an ephemeral server runs; no scheduler, no UI
    "PREFECT_SERVER_SERVICES_TASK_RUN_RECORDER_ENABLED": "true",
    "PREFECT_SERVER_SERVICES_EVENT_PERSISTER_ENABLED": "false",
    "PREFECT_SERVER_SERVICES_EVENT_LOGGER_ENABLED": "false",
    "PREFECT_SERVER_SERVICES_TRIGGERS_ENABLED": "false",
}


def state_dir() -> Path:
    """PREFECT_HOME/gesturedb-server: the state file, its lock, the server's log and the client pids."""
    from prefect.settings import PREFECT_HOME

    return Path(PREFECT_HOME.value()).expanduser() / STATE_DIR


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process: alive, not ours
        return True
    return True


def _read_state(path: Path) -> dict | None:
    try:
        state = json.loads(path.read_text())
        return state if isinstance(state, dict) and {"pid", "port", "version", "python"} <= state.keys() else None
    except (OSError, ValueError):
        return None


def _healthy(port: int, timeout: float = 2.0) -> bool:
    """Whether a Prefect API answers /api/health on 127.0.0.1:port."""
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health", timeout=timeout) as response:
            return response.status == 200
    except (OSError, ValueError):
        return False


def _free_port() -> int:
    with contextlib.closing(socket.socket(socket.AF_INET, socket.SOCK_STREAM)) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _ours(state: dict) -> bool:
    """A server this Prefect and this Python can use (another virtual environment may share PREFECT_HOME)."""
    import prefect

    return state.get("version") == prefect.__version__ and state.get("python") == sys.prefix


@contextlib.contextmanager
def _locked(directory: Path):
    """One command at a time looks at, or starts, the server of a PREFECT_HOME."""
    import fcntl

    with open(directory / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _spawn(directory: Path) -> dict:
    """Start a server in its own session (it outlives this command) and describe it."""
    from prefect.settings import get_current_settings

    port = _free_port()
    env = {**os.environ, **get_current_settings().to_environment_variables(exclude_unset=True), **SERVER_ENV}
    env.pop("PREFECT_API_URL", None)
    package_root = str(Path(__file__).resolve().parents[1])  # `-m flows.server` from any folder
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [package_root, env.get("PYTHONPATH")]))
    with open(directory / "server.log", "wb") as log:
        proc = subprocess.Popen([sys.executable, "-m", "flows.server", str(port)], stdin=subprocess.DEVNULL,
                                stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True,
                                cwd=directory)
    import prefect

    return {"pid": proc.pid, "port": port, "version": prefect.__version__, "python": sys.prefix,
            "started": time.time()}


def _lease(directory: Path, server_pid: int) -> None:
    """Mark this process as a client of the server until it exits (the server does not idle out under it)."""
    clients = directory / "clients"
    clients.mkdir(exist_ok=True)
    path = clients / str(os.getpid())
    path.write_text(str(server_pid))
    if path not in _LEASES:
        _LEASES.add(path)
        atexit.register(path.unlink, missing_ok=True)


_LEASES: set[Path] = set()


def shared_api_url() -> str | None:
    """The API URL of this PREFECT_HOME's shared server, started when there is none; None: use Prefect's own."""
    if os.name != "posix" or os.environ.get("GESTUREDB_PREFECT_SERVER", "shared") != "shared":
        return None
    try:
        directory = state_dir()
        directory.mkdir(parents=True, exist_ok=True)
        with _locked(directory):
            state = _read_state(directory / "server.json")
            usable = state is not None and _ours(state) and _alive(state["pid"])
            if usable and not _healthy(state["port"]) and time.time() - state["started"] > STARTUP_TIMEOUT:
                usable = False  # alive but not answering long after its start: start another
            if not usable:
                state = _spawn(directory)
                (directory / "server.json").write_text(json.dumps(state))
            _lease(directory, state["pid"])
        deadline = state["started"] + STARTUP_TIMEOUT
        while not _healthy(state["port"]):
            if not _alive(state["pid"]) or time.time() > deadline:
                return None
            time.sleep(0.1)
        return f"http://127.0.0.1:{state['port']}/api"
    except OSError:
        return None


# --- the server process: `python -m flows.server PORT` ----------------------------------------------
def _live_clients(directory: Path, server_pid: int) -> int:
    live = 0
    for path in (directory / "clients").glob("*"):
        try:
            pid, served_by = int(path.name), int(path.read_text() or 0)
        except (OSError, ValueError):
            continue
        if served_by != server_pid:
            continue
        if _alive(pid):
            live += 1
        else:
            path.unlink(missing_ok=True)
    return live


def _watch(server, directory: Path, idle_seconds: float) -> None:
    """Stop the server once it has had no live client for idle_seconds, or its state file names another."""
    me, idle_since = os.getpid(), time.monotonic()
    while not server.should_exit:
        time.sleep(min(5.0, idle_seconds / 4))
        state = _read_state(directory / "server.json")
        if _live_clients(directory, me):
            idle_since = time.monotonic()
        elif state is None or state["pid"] != me or time.monotonic() - idle_since > idle_seconds:
            server.should_exit = True


def serve(port: int) -> None:
    """Run the API on 127.0.0.1:port until idle (the watchdog thread) or terminated."""
    import threading

    import uvicorn

    from prefect.server.api.server import create_app

    directory = Path.cwd()
    idle = float(os.environ.get("GESTUREDB_PREFECT_SERVER_IDLE", IDLE_SECONDS))
    server = uvicorn.Server(uvicorn.Config(create_app(ephemeral=True, final=True), host="127.0.0.1", port=port,
                                           log_level="error", lifespan="on"))
    threading.Thread(target=_watch, args=(server, directory, idle), daemon=True).start()
    try:
        server.run()
    finally:
        state = _read_state(directory / "server.json")
        if state is not None and state["pid"] == os.getpid():
            (directory / "server.json").unlink(missing_ok=True)


if __name__ == "__main__":
    serve(int(sys.argv[1]))
