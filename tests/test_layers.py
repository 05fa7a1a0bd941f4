"""One layer order and no import loop: each package, imported alone in a fresh interpreter, loads only racer's
packages below it (``docs``' design page draws the same order)."""

import json
import subprocess
import sys

import pytest

#: Bottom to top; a package may load what stands before it, never what stands after.
LAYERS = ("keys", "atomic", "protocol", "stats", "envs", "transforms", "track", "teacher", "laps", "warmup", "task",
          "evaluation", "models", "losses", "training", "tuning", "explain")  # fmt: skip


def loaded(package: str) -> set[str]:
    """racer's top-level modules and packages that ``import racer.PACKAGE`` loads, itself excluded."""
    code = (f"import json, sys, racer.{package}; "
            "print(json.dumps(sorted({n.split('.')[1] for n in sys.modules if n.startswith('racer.')})))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    return set(json.loads(out.stdout)) - {package}


@pytest.mark.parametrize("package", LAYERS)
def test_a_package_loads_only_the_layers_below_it(package):
    above = set(LAYERS[LAYERS.index(package) + 1 :])
    assert not loaded(package) & above, f"racer.{package} loads {sorted(loaded(package) & above)}, which stand above it"


def test_the_env_and_the_track_model_stand_alone():
    assert not loaded("envs") & {"transforms", "track", "teacher", "evaluation", "laps", "warmup", "task"}
    assert not loaded("track") & {"envs", "transforms", "teacher", "evaluation", "laps", "warmup", "task"}
