"""moderngl renderers of a thread share one GL context: creating and closing many (the swap check makes one per
candidate part) neither leaks memory nor changes a render."""

import gc

import numpy as np
import psutil

from tests.conftest import box_model
from twinspect.core import Pose
from twinspect.render import create_renderer


def test_renderers_share_a_context_and_release_their_objects(vga_camera):
    pose = Pose(np.eye(3), [0, 0, 500.0])
    a = create_renderer(box_model(), "moderngl")
    b = create_renderer(box_model((30.0, 30.0, 30.0)), "moderngl")
    assert a._ctx is b._ctx
    ref = a.render(pose, vga_camera)
    b.render(pose, vga_camera)
    b.close()
    b.close()  # twice is fine
    again = a.render(pose, vga_camera)  # the other renderer's release leaves this one intact
    assert (again.depth_mm == ref.depth_mm).all() and (again.rgb == ref.rgb).all()
    a.close()


def test_create_and_close_does_not_grow_memory(vga_camera):
    pose = Pose(np.eye(3), [0, 0, 500.0])
    model = box_model()

    def cycle(n):
        for _ in range(n):
            with create_renderer(model, "moderngl") as r:
                r.render(pose, vga_camera)
        gc.collect()
        return psutil.Process().memory_info().rss / 2**20

    start = cycle(20)
    assert cycle(200) - start < 5.0  # a context per renderer: ~10 MB for 200
