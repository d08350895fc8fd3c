"""`hil sweep --engine ray --ray-address` against a 2-node Ray cluster on 127.0.0.1.

The head is started with `ray start --head`. The second node joins through the call `ray start
--address` makes (`ray._private.node.Node(..., head=False)`), because the command itself cannot
put a second node on the loopback address: with RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 (what keeps
Ray's servers and its address lookup on 127.0.0.1) it refuses to join any cluster, and without it
it replaces `--node-ip-address 127.0.0.1` by the machine's routable address. Each node runs in its
own session; every process of the cluster is found by those sessions or by the cluster's temp dir
and ended by process id, so no other Ray on the machine is touched.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from toolbox import SMOKE_SWEEP

pytestmark = pytest.mark.timeout(300)

BIN = Path(sys.executable).parent
LOOPBACK = "127.0.0.1"
RUNS = int(SMOKE_SWEEP[SMOKE_SWEEP.index("--runs") + 1])
# Everything but these is fixed by the seed.
RUN_DEPENDENT = ("engine", "runs_per_node", "wall_time_s")
OBJECT_STORE_BYTES = 100 * 1024 * 1024
# What `ray start --address ADDR --node-ip-address 127.0.0.1 --num-cpus 1` starts, minus its refusals.
JOIN_SCRIPT = """\
import sys
from ray._private.node import Node
from ray._private.parameter import RayParams

address, agent_port, object_store_bytes = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
params = RayParams(gcs_address=address, node_ip_address="127.0.0.1", node_name="127.0.0.1", num_cpus=1,
                   object_store_memory=object_store_bytes, dashboard_agent_listen_port=agent_port)
Node(params, head=False, shutdown_at_exit=False, spawn_reaper=False, connect_only=False)
"""


@dataclass(frozen=True)
class Cluster:
    """A running cluster: its GCS address, the environment a driver needs, its sessions and temp dir."""

    address: str
    env: dict[str, str]
    sessions: tuple[int, ...]
    temp_dir: Path

    def pids(self) -> set[int]:
        """Every live process of this cluster."""
        return _cluster_pids(self.sessions, self.temp_dir)

    def node_ids(self) -> set[str]:
        """The node ids its raylets were started with."""
        ids = set()
        for pid in self.pids():
            for arg in _cmdline(pid):
                if arg.startswith("--node_id="):
                    ids.add(arg.removeprefix("--node_id="))
        return ids


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind((LOOPBACK, 0))
        return probe.getsockname()[1]


def _driver_env() -> dict[str, str]:
    """What a driver of the cluster needs: its token (`ray start` asks for one, every driver the same)."""
    unset = ("RAY_ADDRESS", "RAY_AUTH_TOKEN_PATH", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER")
    env = {k: v for k, v in os.environ.items() if k not in unset}
    # Usage stats off: no report leaves the machine.
    return {**env, "RAY_USAGE_STATS_ENABLED": "0", "RAY_AUTH_TOKEN": secrets.token_hex(32)}


def _start_in_session(name: str, command: list[str], env: dict[str, str], sessions: list[int]) -> None:
    """Run a node starter in a new session, whose id every process it leaves behind keeps."""
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               start_new_session=True)
    sessions.append(process.pid)
    try:
        out, _ = process.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        process.kill()
        out, _ = process.communicate()
    if process.returncode != 0:
        raise RuntimeError(f"{name} failed (exit {process.returncode}):\n{out}")


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


def _session_of(pid: int) -> int | None:
    """The session id of a live process; None when it is gone or a zombie (it has ended)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rpartition(")")[2].split()  # after the command name, which may hold spaces
    return None if fields[0] == "Z" else int(fields[3])


def _cluster_pids(sessions: tuple[int, ...], temp_dir: Path) -> set[int]:
    pids = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        pid = int(entry.name)
        session = _session_of(pid)
        if session is not None and (session in sessions or any(str(temp_dir) in arg for arg in _cmdline(pid))):
            pids.add(pid)
    return pids


def _end(pids_of, grace_s: float = 3.0) -> set[int]:
    """SIGTERM what `pids_of()` names, SIGKILL what is left after `grace_s` (as `ray stop --force`); survivors."""
    for sig, wait_s in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 5.0)):
        for pid in pids_of():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)
        deadline = time.monotonic() + wait_s
        while pids_of() and time.monotonic() < deadline:
            time.sleep(0.1)
    return pids_of()


@pytest.fixture(scope="module")
def ray_cluster():
    """A head and a second node on 127.0.0.1, 1 CPU each; all its processes ended afterwards, even on failure."""
    if importlib.util.find_spec("ray") is None:
        pytest.skip("the ray extra is not installed: pip install -e '.[ray]'")
    # Short: Ray's unix socket paths under it must fit in 107 bytes.
    temp_dir = Path(tempfile.mkdtemp(prefix="hilray"))
    env, sessions = _driver_env(), []
    # `hil sweep` sets this itself for an address on 127.0.0.1; the nodes need it given.
    node_env = {**env, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    try:
        port = _free_port()
        address = f"{LOOPBACK}:{port}"
        # A free agent port per node: the default (52365) is the same on both.
        head = [str(BIN / "ray"), "start", "--head", "--node-ip-address", LOOPBACK, "--port", str(port),
                "--num-cpus", "1", "--include-dashboard=false", "--disable-usage-stats", "--temp-dir", str(temp_dir),
                "--object-store-memory", str(OBJECT_STORE_BYTES), "--dashboard-agent-listen-port", str(_free_port())]
        _start_in_session("ray start --head", head, node_env, sessions)
        join = [sys.executable, "-c", JOIN_SCRIPT, address, str(_free_port()), str(OBJECT_STORE_BYTES)]
        _start_in_session("the second node", join, node_env, sessions)
        cluster = Cluster(address, env, tuple(sessions), temp_dir)
        assert len(cluster.node_ids()) == 2, f"expected 2 raylets, found {cluster.node_ids()}"
        yield cluster
    finally:
        survivors = _end(lambda: _cluster_pids(tuple(sessions), temp_dir))
        shutil.rmtree(temp_dir, ignore_errors=True)
        assert not survivors, f"Ray processes still alive after SIGKILL: {sorted(survivors)}"


def _sweep(env: dict[str, str], json_path: Path, *args: str) -> tuple[int, dict]:
    result = subprocess.run([str(BIN / "hil"), *SMOKE_SWEEP, *args, "--json", str(json_path)], env=env,
                            capture_output=True, text=True, timeout=240)
    assert json_path.exists(), f"hil sweep {' '.join(args)} wrote no JSON (exit {result.returncode}):\n{result.stderr}"
    return result.returncode, json.loads(json_path.read_text())


def _fixed_part(data: dict) -> dict:
    return {k: v for k, v in data.items() if k not in RUN_DEPENDENT}


def test_sweep_on_the_cluster_uses_both_nodes_and_matches_the_local_pool(ray_cluster, local_sweep, tmp_path):
    local_code, local, _ = local_sweep
    ray_code, on_ray = _sweep(ray_cluster.env, tmp_path / "ray.json", "--engine", "ray",
                              "--ray-address", ray_cluster.address)
    assert ray_code == local_code == 0
    assert _fixed_part(on_ray) == _fixed_part(local)
    assert local["engine"] == "local" and local["runs_per_node"] == {socket.gethostname(): RUNS}
    assert on_ray["engine"] == "ray"
    assert set(on_ray["runs_per_node"]) == ray_cluster.node_ids()  # both nodes ran runs
    assert sum(on_ray["runs_per_node"].values()) == RUNS


def test_a_driver_with_a_wrong_cluster_token_is_exit_2(ray_cluster, tmp_path):
    env = {**ray_cluster.env, "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    result = subprocess.run([str(BIN / "hil"), *SMOKE_SWEEP, "--engine", "ray", "--ray-address", ray_cluster.address],
                            env=env, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    assert "--ray-address" in result.stderr and "Traceback" not in result.stderr


def _is_loopback(hex_address: str) -> bool:
    """A /proc/net address (hex, in the kernel's byte order) within 127.0.0.0/8 or ::1."""
    if len(hex_address) == 8:
        return int(hex_address[6:8], 16) == 127
    # Four 32-bit words, each in host (little-endian) order.
    words = [hex_address[i:i + 8].upper() for i in range(0, 32, 8)]
    if words[:3] == ["00000000", "00000000", "FFFF0000"]:  # IPv4-mapped IPv6
        return _is_loopback(words[3])
    return words == ["00000000", "00000000", "00000000", "01000000"]


def _sockets_by_inode() -> dict[str, tuple[str, str, str]]:
    """inode -> (table, local address, remote address) for every TCP and UDP socket of the machine."""
    sockets = {}
    for table in ("tcp", "tcp6", "udp", "udp6"):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            fields = line.split()
            sockets[fields[9]] = (table, fields[1], fields[2])
    return sockets


def _socket_inodes(pid: int) -> list[str]:
    inodes = []
    try:
        fds = list(Path(f"/proc/{pid}/fd").iterdir())
    except OSError:
        return inodes
    for fd in fds:
        try:
            link = os.readlink(fd)
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.append(link.removeprefix("socket:[").removesuffix("]"))
    return inodes


def test_every_cluster_socket_stays_on_loopback(ray_cluster):
    sockets, offending, seen = _sockets_by_inode(), [], 0
    for pid in ray_cluster.pids():
        for inode in _socket_inodes(pid):
            if inode not in sockets:
                continue  # a unix socket
            seen += 1
            table, local, remote = sockets[inode]
            for address in (local, remote):
                host, port = address.split(":")
                if int(port, 16) != 0 and not _is_loopback(host):
                    offending.append(f"pid {pid} {' '.join(_cmdline(pid))[:80]}: {table} {local} -> {remote}")
    assert seen, "found no TCP or UDP socket of the cluster's processes"
    assert not offending, "Ray sockets off the loopback address:\n" + "\n".join(offending)
