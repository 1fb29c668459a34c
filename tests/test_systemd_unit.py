"""The shipped systemd unit as systemd itself reads it: `systemd-analyze verify`, installed where the README says
(/opt/eiknn-hil, /etc/systemd/system), and with the drop-in ops/systemd-scenario installs in the VM guest.

`verify --root=DIR` resolves every path the unit names inside DIR, so DIR gets the distribution's units (the
targets the unit is ordered after), the unit itself, and the executables at the paths it names. Skipped where
systemd is not installed; the unit under a running systemd is ops/systemd-scenario's job (in the VM).
"""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parent.parent
UNIT = ROOT / "ops" / "eiknn-hil.service"
ANALYZE = shutil.which("systemd-analyze")
SYSTEM_UNITS = next((p for p in (Path("/usr/lib/systemd/system"), Path("/lib/systemd/system")) if p.is_dir()), None)

pytestmark = pytest.mark.skipif(ANALYZE is None or SYSTEM_UNITS is None, reason="systemd is not installed here")


def _systemd_check() -> ModuleType:
    """ops/systemd_check.py, loaded from its file (ops/ is not a package)."""
    if "systemd_check" not in sys.modules:
        spec = importlib.util.spec_from_file_location("systemd_check", ROOT / "ops" / "systemd_check.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules["systemd_check"] = module  # its dataclasses look their module up there
        spec.loader.exec_module(module)
    return sys.modules["systemd_check"]


def _root(tmp: Path, checkout: Path) -> Path:
    """A file system root holding the distribution's units, the unit, and the checkout's two executables."""
    root = tmp / "root"
    shutil.copytree(SYSTEM_UNITS, root / "usr/lib/systemd/system", symlinks=True)
    (root / "lib").symlink_to("usr/lib")
    (root / "etc/systemd/system").mkdir(parents=True)
    shutil.copyfile(UNIT, root / "etc/systemd/system" / UNIT.name)
    for name in ("ops/can-up", ".venv/bin/hil"):
        target = root / checkout.relative_to("/") / name
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text("#!/bin/sh\n")
        target.chmod(0o755)
    return root


def _verify(root: Path) -> subprocess.CompletedProcess[str]:
    assert ANALYZE is not None
    return subprocess.run([ANALYZE, "verify", "--man=no", f"--root={root}", UNIT.name],
                          capture_output=True, text=True, timeout=60)  # fmt: skip


def test_shipped_unit_passes_systemd_analyze_verify(tmp_path: Path) -> None:
    result = _verify(_root(tmp_path, Path("/opt/eiknn-hil")))
    assert result.returncode == 0 and not (result.stdout + result.stderr).strip(), result.stdout + result.stderr


def test_verify_catches_a_broken_unit(tmp_path: Path) -> None:
    """The check above can fail: an unknown key and a missing executable are both reported."""
    root = _root(tmp_path, Path("/opt/eiknn-hil"))
    unit = root / "etc/systemd/system" / UNIT.name
    unit.write_text(unit.read_text().replace("Restart=on-failure", "Restart=on-failure\nRestartt=always")
                    .replace("/.venv/bin/hil run", "/.venv/bin/hill run"))  # fmt: skip
    result = _verify(root)
    assert "Restartt" in result.stderr and "hill" in result.stderr


def test_the_vm_dropin_keeps_the_unit_valid(tmp_path: Path) -> None:
    """ops/systemd-scenario's drop-in (the checkout's paths, vcan0, numba's cache, ProtectHome for an interpreter
    under /root) still verifies, and replaces ExecStart/ExecStartPre rather than adding a second command."""
    checkout = Path("/srv/checkout")
    root = _root(tmp_path, checkout)
    text = _systemd_check().dropin(checkout, Path("/root/.pyenv/versions/3.12.0"))
    assert "ExecStart=\n" in text and "ExecStartPre=\n" in text
    assert "BindReadOnlyPaths=/root/.pyenv/versions/3.12.0" in text and "ProtectHome=tmpfs" in text
    dropins = root / "etc/systemd/system" / f"{UNIT.name}.d"
    dropins.mkdir()
    (dropins / "checkout.conf").write_text(text)
    result = _verify(root)
    assert result.returncode == 0 and not (result.stdout + result.stderr).strip(), result.stdout + result.stderr


def test_dropin_leaves_protect_home_alone_when_nothing_lives_there() -> None:
    text = _systemd_check().dropin(Path("/opt/eiknn-hil"), Path("/usr"))
    assert "ProtectHome" not in text and "BindReadOnlyPaths" not in text


def test_guest_config_is_a_valid_service_config(tmp_path: Path) -> None:
    from hil.service.config import load_config

    path = tmp_path / "hil.toml"
    path.write_text(_systemd_check().guest_config())
    config = load_config(path)
    assert config.bus.channel == "vcan0" and config.control.arm is False
    assert config.control.realtime_priority == _systemd_check().REALTIME_PRIORITY  # the sandbox must allow it
    assert str(config.logging.dir) == "/var/lib/eiknn-hil/logs"  # the unit's StateDirectory, as shipped


def test_shipped_unit_exposure_is_within_the_limit() -> None:
    """`systemd-analyze security --offline=true` of the shipped unit: at most MAX_EXPOSURE (8.0 before its sandbox)."""
    check = _systemd_check()
    score = check.exposure("--offline=true", str(UNIT))
    assert 0.0 <= score <= check.MAX_EXPOSURE, f"exposure {score}: the sandbox lost a line (docs/systemd.md)"


def test_exposure_rises_without_the_sandbox(tmp_path: Path) -> None:
    """The score is read, not assumed: the unit without its hardening lines scores above the limit."""
    check = _systemd_check()
    text = UNIT.read_text()
    sandbox = text[text.index("# Hardening") : text.index("[Install]")]
    bare = tmp_path / UNIT.name
    bare.write_text(text.replace(sandbox, ""))
    assert check.exposure("--offline=true", str(bare)) > check.MAX_EXPOSURE


def test_unit_warnings_are_found_in_what_systemd_prints(tmp_path: Path) -> None:
    """The guest's check for lines PID 1 ignored, on the parser's own words (the guest runs this same systemd)."""
    root = _root(tmp_path, Path("/opt/eiknn-hil"))
    unit = root / "etc/systemd/system" / UNIT.name
    unit.write_text(unit.read_text().replace("LockPersonality=yes", "LockPersonality=yes\nProtectEverything=yes"))
    found = _systemd_check().unit_warnings(_verify(root).stderr)
    assert len(found) == 1 and "ProtectEverything" in found[0], found
    assert not _systemd_check().unit_warnings(_verify(_root(tmp_path / "shipped", Path("/opt/eiknn-hil"))).stderr)


def test_sandbox_reads_a_threads_scheduling_policy() -> None:
    """sandbox() (what the guest reads of the running service) sees a SCHED_FIFO thread at its priority."""
    import os
    import threading

    claimed, done = threading.Event(), threading.Event()
    error: list[OSError] = []

    def fifo_thread() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        except OSError as exc:
            error.append(exc)
        claimed.set()
        done.wait(10)  # asleep at priority 1: takes no CPU from anyone

    thread = threading.Thread(target=fifo_thread)
    thread.start()
    try:
        claimed.wait(10)
        if error:
            pytest.skip(f"SCHED_FIFO not permitted here: {error[0]}")
        s = _systemd_check().sandbox(os.getpid())
    finally:
        done.set()
        thread.join()
    assert s["fifo_threads"] == [1] and s["seccomp"] in ("0", "1", "2") and s["no_new_privs"] in ("0", "1")
