"""Writers on a network file system where ``flock`` does not work across clients.

Two sshfs mounts of one directory stand for two clients of a file server: an exclusive ``flock`` taken
through one mount does not exclude one through the other (the first test shows it), while creating a
name is decided by the server, once.  Writers through both mounts commit to one store; every run lands
once and the store is sound.  Needs root, ``sshd`` and ``sshfs`` (Debian's openssh-server and sshfs);
skipped without them.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dwl_cli import store

pytestmark = pytest.mark.slow
SSHD = shutil.which("sshd") or ("/usr/sbin/sshd" if Path("/usr/sbin/sshd").exists() else None)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def clients(tmp_path_factory: pytest.TempPathFactory):
    """(server directory, mount A, mount B): one directory seen through two sshfs mounts."""
    if os.geteuid() != 0 or SSHD is None or shutil.which("sshfs") is None or not Path("/dev/fuse").exists():
        pytest.skip("needs root, sshd, sshfs and /dev/fuse")
    d = tmp_path_factory.mktemp("netfs")
    key, host = d / "id", d / "host"
    for k in (key, host):
        subprocess.run(["ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-f", str(k)], check=True)
    (d / "authorized").write_text(Path(f"{key}.pub").read_text())
    port = _free_port()
    Path("/run/sshd").mkdir(exist_ok=True)
    sshd = subprocess.Popen([SSHD, "-D", "-e", "-p", str(port), "-o", "ListenAddress=127.0.0.1", "-h", str(host),
                             "-o", f"AuthorizedKeysFile={d / 'authorized'}", "-o", "PermitRootLogin=prohibit-password",
                             "-o", "StrictModes=no"], stderr=subprocess.DEVNULL)
    server, mounts = d / "server", [d / "a", d / "b"]
    for p in (server, *mounts):
        p.mkdir()
    try:
        for m in mounts:
            for _ in range(50):
                r = subprocess.run(["sshfs", "-p", str(port), "-o", f"IdentityFile={key},StrictHostKeyChecking=no,"
                                    "UserKnownHostsFile=/dev/null,BatchMode=yes,cache=no",
                                    f"root@127.0.0.1:{server}", str(m)], capture_output=True)
                if r.returncode == 0:
                    break
                time.sleep(0.1)
            else:
                pytest.skip(f"sshfs could not mount: {r.stderr.decode()[-200:]}")
        yield server, *mounts
    finally:
        for m in mounts:
            subprocess.run(["fusermount", "-u", str(m)], capture_output=True)
        sshd.terminate()
        sshd.wait(10)


def test_flock_does_not_exclude_across_the_two_clients_but_creating_a_name_does(clients) -> None:
    _, a, b = clients
    fa, fb = os.open(a / "lock", os.O_RDWR | os.O_CREAT), os.open(b / "lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fa, fcntl.LOCK_EX | fcntl.LOCK_NB)
        fcntl.flock(fb, fcntl.LOCK_EX | fcntl.LOCK_NB)  # granted too: a lock would not serialize these writers
    finally:
        os.close(fa)
        os.close(fb)
    (a / "x").write_text("1")
    os.link(a / "x", a / "y")
    with pytest.raises(FileExistsError):
        os.link(b / "x", b / "y")


def test_writers_through_both_clients_commit_every_run_once(clients) -> None:
    server, a, b = clients
    dwl = [sys.executable, "-m", "dwl_cli"]
    subprocess.run([*dwl, "demonstrate", "--store", str(a / "st"), "-q"], check=True, stdout=subprocess.DEVNULL)
    procs = [subprocess.Popen([*dwl, "practice", "--store", str((a, b)[i % 2] / "st"), "--runs", "2", "--seed", str(i),
                               "-q", "--lock-timeout", "300"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
             for i in range(6)]
    errors = [p.communicate(timeout=600)[1].decode() for p in procs]
    assert [p.returncode for p in procs] == [0] * 6, errors
    s = store.read_summary(server / "st")
    assert [r.run_id for r in s.runs] == list(range(1, 14))
    assert sorted((r.seed, r.kind) for r in s.runs if r.kind == "practice") == sorted((i, "practice") for i in range(6) for _ in range(2))
    out = subprocess.run([*dwl, "check", "--store", str(b / "st")], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout
    assert "12 weight updates recomputed" in out.stdout
