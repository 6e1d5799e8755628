"""``--backend ray`` with a bad ``--address``: a one-line error at once, before the run writes
anything (Ray itself would retry an unreachable head for minutes). No Ray cluster is started;
the cluster tests are tests/test_ray_cluster_sim.py."""

from __future__ import annotations

import socket
import time

import pytest

pytest.importorskip("ray", reason="the Ray backend's checks need Ray: pip install 'sbgrasp[ray]'")

from sbgrasp.cli import main  # noqa: E402
from sbgrasp.trials.backends import RayClusterUnreachable, check_ray_address  # noqa: E402


def _closed_port() -> int:
    """A port on 127.0.0.1 that nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_an_unreachable_address_fails_fast_and_names_the_fix():
    address = f"127.0.0.1:{_closed_port()}"
    t0 = time.monotonic()
    with pytest.raises(RayClusterUnreachable, match=rf"no Ray cluster answers at {address}.*ray start --head"):
        check_ray_address(address, timeout_s=1.0)
    assert time.monotonic() - t0 < 2.0
    with pytest.raises(RayClusterUnreachable):
        check_ray_address(f"ray://{address}", timeout_s=1.0)


@pytest.mark.parametrize("address", ["127.0.0.1", "127.0.0.1:", "127.0.0.1:port", "127.0.0.1:70000", ":6379"])
def test_a_malformed_address_is_refused(address):
    with pytest.raises(ValueError, match="--address must be HOST:PORT"):
        check_ray_address(address)


def test_no_address_and_auto_need_no_check():
    check_ray_address(None)
    check_ray_address("auto")


@pytest.mark.parametrize("address, message", [
    ("127.0.0.1:{closed}", "no Ray cluster answers at 127.0.0.1:{closed}"),
    ("nowhere", "--address must be HOST:PORT"),
])
def test_the_cli_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, address, message):
    closed = _closed_port()
    out = tmp_path / "run"
    rc = main(["trials", "isolated", "--detector", "antipodal", "--trials", "1", "--backend", "ray",
               "--address", address.format(closed=closed), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert message.format(closed=closed) in err and len(err.splitlines()) == 1, err
    assert not out.exists()
