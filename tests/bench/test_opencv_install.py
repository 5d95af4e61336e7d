"""One opencv distribution provides cv2: the contrib build at the pyproject pin (scripts/one_opencv.sh)."""

import re
from importlib import metadata
from pathlib import Path

import cv2

PYPROJECT = Path(__file__).resolve().parents[2] / "pyproject.toml"


def _opencv_distributions() -> list[str]:
    names = {(d.metadata["Name"] or "").lower().replace("_", "-") for d in metadata.distributions()}
    return sorted(n for n in names if n.startswith("opencv"))


def test_cv2_has_the_point_pair_feature_matcher():
    assert hasattr(cv2, "ppf_match_3d")
    assert hasattr(cv2.ppf_match_3d, "PPF3DDetector")
    assert hasattr(cv2, "ppf_match_3d_ICP") or hasattr(cv2.ppf_match_3d, "ICP")


def test_exactly_one_opencv_distribution_at_the_pinned_version():
    assert _opencv_distributions() == ["opencv-contrib-python-headless"]
    pin = re.search(r'"opencv-contrib-python-headless==([0-9.]+)"', PYPROJECT.read_text()).group(1)
    assert metadata.version("opencv-contrib-python-headless") == pin
    assert cv2.__version__ == ".".join(pin.split(".")[:3])
