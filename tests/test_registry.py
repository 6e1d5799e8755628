"""The detector registry: built-ins survive every import / registration order; spec errors are clear.

Import state is global, so each order runs in a fresh interpreter (``python -c``).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
BUILTINS = ("antipodal", "oracle", "physics-oracle")
LEARNED = ("baseline", "full", "full+fs", "full+obs")

# what each fresh interpreter does first; then the common check below runs
ORDERS = {
    "registry_first": "import sbgrasp.detectors.registry",
    "package_first": "import sbgrasp.detectors",
    "learned_module_first": "import sbgrasp.detectors.learned",
    "antipodal_module_first": "import sbgrasp.detectors.antipodal, sbgrasp.detectors.oracle",
    "register_before_lookup": ("from sbgrasp.detectors.registry import register_detector\n"
                               "register_detector('mine', lambda **kw: (lambda inp: None))"),
    "register_then_learned": ("from sbgrasp.detectors.registry import register_detector\n"
                              "register_detector('mine', lambda **kw: (lambda inp: None))\n"
                              "import sbgrasp.detectors.learned"),
    "learned_then_register": ("import sbgrasp.detectors.learned\n"
                              "from sbgrasp.detectors.registry import register_detector\n"
                              "register_detector('mine', lambda **kw: (lambda inp: None))"),
    "evaluation_first": "from sbgrasp.evaluation.predict import load_for_evaluation",
    "cli_parser_first": "from sbgrasp.cli import build_parser\nbuild_parser()",
}

CHECK = f"""
from sbgrasp.detectors.registry import available_detectors, load_detector
names = set(available_detectors())
missing = [n for n in {BUILTINS + LEARNED!r} if n not in names]
assert not missing, f"missing after this import order: {{missing}} (have {{sorted(names)}})"
for n in {BUILTINS!r}:
    assert load_detector(n).name == n
if 'mine' in names:
    assert load_detector('mine').spec == 'mine'
print("ok", len(names))
"""


@pytest.mark.parametrize("order", sorted(ORDERS))
def test_builtins_survive_every_import_order(order):
    code = ORDERS[order] + "\n" + CHECK
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().splitlines()[-1].startswith("ok")


def test_user_registration_before_the_first_lookup_keeps_the_users_factory():
    code = ("from sbgrasp.detectors.registry import register_detector, load_detector, available_detectors\n"
            "class Mine:\n"
            "    name = 'my-antipodal'\n"
            "    def detect(self, inp):\n"
            "        return None\n"
            "register_detector('antipodal', Mine)\n"
            "assert type(load_detector('antipodal').inner) is Mine\n"
            "assert {'oracle', 'physics-oracle', 'full'} <= set(available_detectors())\n"
            "print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert out.returncode == 0, out.stderr[-3000:]


@pytest.mark.parametrize("learned_import", ["before", "after"])
def test_a_user_factory_for_a_learned_name_wins_whatever_was_imported(learned_import):
    """The registry takes the learned factories from ``learned.factories()``; importing the module
    registers nothing, so it cannot replace a user's factory registered before the first lookup."""
    imp = "import sbgrasp.detectors.learned\n"
    code = ((imp if learned_import == "before" else "")
            + "from sbgrasp.detectors.registry import register_detector, load_detector, detector_keywords\n"
            "register_detector('full', lambda **kw: (lambda inp: None), keywords=('x',))\n"
            + (imp if learned_import == "after" else "")
            + "assert detector_keywords('full') == ('x',)\n"
            "assert load_detector('full', x=1).spec == 'full'\n"
            "assert 'weights' in detector_keywords('baseline') and 'variant' not in detector_keywords('baseline')\n"
            "print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert out.returncode == 0, out.stderr[-3000:]


# ----------------------------------------------------------------------------- spec errors (in-process)


def test_unknown_keyword_names_the_keywords_the_detector_takes():
    from sbgrasp.detectors.registry import DetectorSpecError, load_detector

    with pytest.raises(DetectorSpecError, match=r"takes no keyword argument 'foo'; it takes: .*voxel_m"):
        load_detector("antipodal", foo=1)
    # learned factories are **kw wrappers: the registry still knows LearnedDetector's keywords
    with pytest.raises(DetectorSpecError,
                       match=r"'full' takes no keyword argument 'foo'; it takes: .*collision_detection"):
        load_detector("full", foo=1)
    assert load_detector("oracle", seed=3).inner.seed == 3


def test_detector_keywords():
    from sbgrasp.detectors.registry import DetectorSpecError, detector_keywords

    assert "voxel_m" in detector_keywords("antipodal")
    kw = detector_keywords("full")
    assert {"weights", "seg_weights", "collision_detection"} <= set(kw) and "variant" not in kw
    with pytest.raises(DetectorSpecError, match="unknown detector"):
        detector_keywords("nosuch")


def test_weights_spec_errors(tmp_path):
    from sbgrasp.detectors.registry import DetectorSpecError, load_detector

    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint" * 64)
    with pytest.raises(FileNotFoundError, match="no weights file"):
        load_detector(f"full@{tmp_path / 'missing.pt'}")
    with pytest.raises(DetectorSpecError, match="not a readable checkpoint"):
        load_detector(f"full@{garbage}")
    with pytest.raises(DetectorSpecError, match="is a directory"):
        load_detector(f"full@{tmp_path}")
    with pytest.raises(DetectorSpecError, match="'antipodal' takes no weights"):
        load_detector(f"antipodal@{garbage}")
    with pytest.raises(DetectorSpecError, match="unknown detector 'fancy'"):
        load_detector(f"fancy@{garbage}")
    with pytest.raises(DetectorSpecError, match="give the weights once"):
        load_detector(f"full@{garbage}", weights=str(garbage))


def test_module_callable_spec_errors(tmp_path):
    from sbgrasp.detectors.registry import DetectorSpecError, load_detector

    with pytest.raises(DetectorSpecError, match="cannot import detector module"):
        load_detector("no_such_module_xyz:Thing")
    with pytest.raises(DetectorSpecError, match="has no attribute"):
        load_detector("os:no_such_thing")
    with pytest.raises(DetectorSpecError, match="module:callable"):
        load_detector("os:")
    with pytest.raises(DetectorSpecError, match="is not a class"):
        load_detector("os:getcwd", seed=1)
    with pytest.raises(DetectorSpecError, match="takes no keyword argument 'bogus'"):
        load_detector("tests.crashing_detectors:RaiseOnTrialZero", bogus=1)
    with pytest.raises(DetectorSpecError, match="non-empty"):
        load_detector("")
    with pytest.raises(FileNotFoundError, match="grasp folder not found"):
        load_detector(f"npy:{tmp_path / 'none'}")
    with pytest.raises(DetectorSpecError, match="unknown detector 'nosuch'.*NAME@WEIGHTS"):
        load_detector("nosuch")


def test_spec_errors_are_value_errors():
    from sbgrasp.detectors.registry import DetectorFileNotFoundError, DetectorSpecError

    assert issubclass(DetectorSpecError, ValueError)
    assert issubclass(DetectorFileNotFoundError, FileNotFoundError)
    assert issubclass(DetectorFileNotFoundError, ValueError)


def test_function_detector_still_works():
    from sbgrasp.detectors.base import DetectorInput
    from sbgrasp.detectors.registry import load_detector

    det = load_detector("os:getcwd")  # a callable: accepted as a detector (it fails only when called)
    assert det.spec == "os:getcwd"
    inp = DetectorInput(depth_m=np.zeros((4, 4), np.float32), intrinsics=np.eye(3), T_world_cam=np.eye(4))
    with pytest.raises(TypeError):
        det.detect(inp)
