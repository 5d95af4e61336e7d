"""A frame's inspection imports neither Open3D nor matplotlib (70 MB and 40 MB of resident memory)."""

import subprocess
import sys
import textwrap

import numpy as np

from twinspect.synth.dataset import SynthConfig, simulate_view

CHILD = textwrap.dedent("""
    import sys
    import numpy as np
    from twinspect.core import CameraIntrinsics, RGBDFrame
    from twinspect.inspect import Inspector
    from twinspect.inspect.outputs import write_frame_images
    from twinspect.synth.motor import assemble, motor_parts

    d = np.load(sys.argv[1])
    frame = RGBDFrame(d["rgb"], d["depth"], CameraIntrinsics(*d["k"][:4], int(d["k"][4]), int(d["k"][5])))
    with Inspector(assemble(motor_parts())) as ins:
        res = ins.inspect(frame)
        assert res.pose is not None, res.reason
        write_frame_images(res, frame, sys.argv[2], "frame")
    heavy = sorted({m.split(".")[0] for m in sys.modules} & {"open3d", "matplotlib", "torch", "ray", "onnxruntime"})
    print("HEAVY", heavy)
""")


def test_inspection_does_not_import_heavy_libraries(tmp_path):
    frame, _, _, _ = simulate_view(3, SynthConfig(), defects=[{"category": "existence", "coil": 2}])
    k = frame.intrinsics
    np.savez(tmp_path / "f.npz", rgb=frame.rgb, depth=frame.depth_mm,
             k=np.array([k.fx, k.fy, k.cx, k.cy, k.width, k.height]))
    out = subprocess.run([sys.executable, "-c", CHILD, str(tmp_path / "f.npz"), str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "HEAVY []" in out.stdout, out.stdout
    assert (tmp_path / "out" / "frame_depth_dev.png").is_file()
