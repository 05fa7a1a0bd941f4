"""``python -m racer.doctor``: what racer needs, what is installed, and how to fix what is missing.

Checks the Debian packages (torcs, torcs-data; xvfb and xdotool for rendering
instances), the scr_server robot overlay, the Python dependencies and, with
``--run``, starts TORCS once and drives one tick, and a rendering instance once
and reads one frame. Exits 1 when anything is missing.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import shutil
import subprocess
import sys

from racer.envs.torcs.camera import RENDER_PROGRAMS
from racer.envs.torcs.paths import SETUP_HINT, torcs_paths

PYTHON_PACKAGES = ("torch", "torchrl", "tensordict", "gymnasium", "hydra-core", "optuna", "wandb", "numpy", "scipy")


def _debian_version(package: str) -> str | None:
    try:
        out = subprocess.run(
            ["dpkg-query", "-W", "-f=${Status}|${Version}", package], capture_output=True, text=True, check=False
        )
    except FileNotFoundError:
        return None
    status, _, version = out.stdout.partition("|")
    return version if "install ok installed" in status else None


def checks(run: bool = False) -> list[tuple[str, bool, str]]:
    """(what, ok, detail) rows; detail is the version found or the fix."""
    rows = []
    for pkg in ("torcs", "torcs-data"):
        v = _debian_version(pkg)
        rows.append((f"Debian package {pkg}", v is not None, v or f"missing; {SETUP_HINT}"))
    paths = torcs_paths()
    rows.append(("torcs-bin", paths.binary.is_file(), str(paths.binary) if paths.binary.is_file() else f"missing; {SETUP_HINT}"))
    rows.append(("scr_server robot", paths.robot.is_file(), str(paths.robot) if paths.robot.is_file() else f"not built; {SETUP_HINT}"))
    for program, package in RENDER_PROGRAMS.items():
        found = shutil.which(program)
        rows.append((f"{program} (env.camera)", found is not None, found or f"missing (Debian package {package}); {SETUP_HINT}"))
    for pkg in PYTHON_PACKAGES:
        try:
            rows.append((f"python {pkg}", True, importlib.metadata.version(pkg)))
        except importlib.metadata.PackageNotFoundError:
            rows.append((f"python {pkg}", False, "missing; run `.venv/bin/pip install -e .`"))
    if run and all(ok for _, ok, _ in rows):
        rows.append(_smoke())
        rows.append(_camera_smoke())
    return rows


def _smoke() -> tuple[str, bool, str]:
    from racer.envs.torcs.client import ScrClient
    from racer.envs.torcs.instance import TorcsInstance, port_is_free
    from racer.protocol import Command
    from racer.envs.torcs.race_file import RaceConfig

    port = next((p for p in range(3001, 3100) if port_is_free(p)), None)
    if port is None:
        return ("TORCS smoke run", False, "no free UDP port in 3001-3099")
    try:
        with TorcsInstance(RaceConfig(), port=port), ScrClient(port) as client:
            client.identify()
            client.exchange(Command())
        return ("TORCS smoke run", True, f"identified and exchanged one tick on UDP port {port}")
    except Exception as e:  # report, don't crash the doctor
        return ("TORCS smoke run", False, f"{type(e).__name__}: {e}")


def _camera_smoke() -> tuple[str, bool, str]:
    from racer.envs import TorcsEnv
    from racer.envs.torcs.camera import CameraConfig
    from racer.envs.torcs.instance import port_is_free

    port = next((p for p in range(3001, 3100) if port_is_free(p)), None)
    if port is None:
        return ("rendering smoke run", False, "no free UDP port in 3001-3099")
    env = TorcsEnv(port=port, camera=CameraConfig(width=64, height=48))
    try:
        rgb = env.reset()["camera", "rgb"]
        if float(rgb.float().std()) < 1.0:
            return ("rendering smoke run", False, "the first frame is blank: Mesa's software OpenGL rendered nothing")
        return ("rendering smoke run", True, f"a {rgb.shape[1]}x{rgb.shape[0]} frame of the first tick on UDP port {port}")
    except Exception as e:  # report, don't crash the doctor
        return ("rendering smoke run", False, f"{type(e).__name__}: {e}")
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m racer.doctor", description=__doc__.splitlines()[0])
    parser.add_argument("--run", action="store_true",
                        help="also start TORCS once and exchange one tick, and render one frame")  # fmt: skip
    args = parser.parse_args(argv)
    rows = checks(run=args.run)
    width = max(len(what) for what, _, _ in rows)
    for what, ok, detail in rows:
        print(f"{'ok  ' if ok else 'MISS'}  {what:<{width}}  {detail}")
    bad = [what for what, ok, _ in rows if not ok]
    print("racer doctor: everything in place" if not bad else f"racer doctor: {len(bad)} problem(s)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
