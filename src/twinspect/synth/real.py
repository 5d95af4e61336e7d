"""The real reference frame: LM-O (Linemod-Occluded, BOP) scene 2 image 3 with its eight objects, read from
``../shared/data/lmo`` (see its README), for tests and benchmarks on real Kinect v1 depth.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["LMO_RELATIVE", "find_lmo", "lmo_scene"]

LMO_RELATIVE = Path("shared") / "data" / "lmo"


def find_lmo(root: str | Path | None = None) -> Path | None:
    """The LM-O folder (``camera.json``, ``models/``, ``test/000002``): ``root`` or ``../shared/data/lmo``."""
    cands = [Path(root)] if root is not None else [Path.cwd().parent / LMO_RELATIVE,
                                                   Path(__file__).resolve().parents[4] / LMO_RELATIVE]
    for c in cands:
        if (c / "camera.json").is_file():
            return c
    return None


def lmo_scene(root: str | Path | None = None, obj_id: int = 5, scene_id: int = 2, im_id: int = 3):
    """The real LM-O frame with one object: ``(frame, model, pose_gt, box)`` (box = BOP ``bbox_visib``).

    Raises
    ------
    DataFormatError
        When the data is not found.
    """
    from twinspect.cad.loaders import load_mesh
    from twinspect.core.errors import DataFormatError
    from twinspect.io.atomic import read_json
    from twinspect.io.bop import load_bop_frame

    path = find_lmo(root)
    if path is None:
        raise DataFormatError(f"LM-O data not found (looked for {root or '../shared/data/lmo'}/camera.json)")
    scene_dir = path / "test" / f"{scene_id:06d}"
    frame, gts, _ = load_bop_frame(scene_dir, im_id, path / "camera.json")
    idx = [g.obj_id for g in gts].index(obj_id) if obj_id in [g.obj_id for g in gts] else None
    if idx is None:
        raise DataFormatError(f"{scene_dir}: image {im_id} has no instance of object {obj_id}")
    model = load_mesh(path / "models" / f"obj_{obj_id:06d}.ply", unit="mm", name=f"lmo_obj_{obj_id:02d}")
    info_path = scene_dir / "scene_gt_info.json"
    box = None
    if info_path.is_file():
        x, y, w, h = read_json(info_path)[str(im_id)][idx]["bbox_visib"]
        box = (int(x), int(y), int(x + w), int(y + h))
    return frame, model, gts[idx].pose, box
