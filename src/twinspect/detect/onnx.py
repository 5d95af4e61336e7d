"""The ``onnx`` detector backend: a YOLOv8 detector exported to ONNX, run with onnxruntime (no torch).

The ``.onnx`` file must have a ``detector.json`` beside it (written by ``twinspect train-detector``)::

    {"format": "twinspect-detector", "format_version": 1, "model": "detector.onnx", "output_format": "yolov8",
     "class_names": ["axial_flux_motor"], "imgsz": 320, "ultralytics_version": "8.3.x", "training": {...}}

Inference: letterbox to ``imgsz x imgsz`` (grey 114 padding, RGB, 0-1 floats, NCHW), one session run, YOLOv8
decoding and greedy NMS in numpy, boxes mapped back to the original image.
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.config import check_fractions, check_ints
from twinspect.core.errors import DetectionError
from twinspect.core.frame import RGBDFrame
from twinspect.core.geometry import box_mask
from twinspect.detect.base import Detection
from twinspect.detect.yolo_decode import decode_yolov8, letterbox, nms

__all__ = [
    "OnnxDetector",
    "OnnxDetectorConfig",
    "OnnxPrediction",
    "DetectorInfo",
    "read_detector_json",
    "DETECTOR_JSON",
    "DETECTOR_FORMAT",
]

log = logging.getLogger(__name__)

DETECTOR_JSON = "detector.json"
DETECTOR_FORMAT = "twinspect-detector"
OUTPUT_FORMATS = ("yolov8",)


@dataclass(frozen=True)
class OnnxDetectorConfig:
    """Post-processing and runtime settings of :class:`OnnxDetector`.

    Parameters
    ----------
    conf_threshold : float
        Minimum class score of a candidate box.
    iou_threshold : float
        NMS suppresses a box whose IoU with a better one exceeds this.
    max_detections : int
        At most this many detections per image, best first.
    threads : int
        onnxruntime intra-op threads (0 = one per physical core). One thread is the default: a YOLOv8n at 320 px
        takes ~17 ms with it on a busy 2-core machine, and more threads gain little there.
    spinning : bool
        Let idle intra-op threads busy-wait (onnxruntime's default). Off by default: on a shared CPU spinning
        threads doubled the median latency (33 vs 17 ms with 2 threads).
    """

    conf_threshold: float = 0.25
    iou_threshold: float = 0.45
    max_detections: int = 20
    threads: int = 1
    spinning: bool = False

    def __post_init__(self) -> None:
        check_fractions(self, "conf_threshold", "iou_threshold")
        check_ints(self, "max_detections", minimum=1)
        check_ints(self, "threads")


@dataclass(frozen=True)
class DetectorInfo:
    """The content of ``detector.json`` that inference relies on (the full dict stays in ``raw``)."""

    path: Path
    model: str
    class_names: tuple[str, ...]
    imgsz: int
    output_format: str
    raw: dict


@dataclass(frozen=True, eq=False)
class OnnxPrediction:
    """Raw output of one image, in original pixel coordinates.

    Attributes
    ----------
    boxes_xyxy : (n, 4) float64
        Continuous pixel boxes (pixel ``i`` spans ``[i, i + 1)``), best score first.
    scores : (n,) float64
    class_ids : (n,) int64
    preprocess_ms, inference_ms, postprocess_ms : float
        Wall time of letterboxing, of the onnxruntime call alone and of decoding + NMS.
    """

    boxes_xyxy: np.ndarray
    scores: np.ndarray
    class_ids: np.ndarray
    preprocess_ms: float
    inference_ms: float
    postprocess_ms: float


def read_detector_json(path: str | os.PathLike[str]) -> DetectorInfo:
    """Read and check a ``detector.json``; raise :class:`DetectionError` naming the file and the bad field."""
    path = Path(path)
    if not path.is_file():
        raise DetectionError(
            f"{path}: detector description not found; an ONNX detector needs the {DETECTOR_JSON} written beside "
            f"it by 'twinspect train-detector' (model, class_names, imgsz)"
        )
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DetectionError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(raw, dict):
        raise DetectionError(f"{path}: expected a JSON object, got {type(raw).__name__}")
    if raw.get("format", DETECTOR_FORMAT) != DETECTOR_FORMAT:
        raise DetectionError(f"{path}: 'format' must be {DETECTOR_FORMAT!r}, got {raw.get('format')!r}")
    for key in ("model", "class_names", "imgsz"):
        if key not in raw:
            raise DetectionError(f"{path}: missing the field {key!r}")
    model, names, imgsz = raw["model"], raw["class_names"], raw["imgsz"]
    if not isinstance(model, str) or not model:
        raise DetectionError(f"{path}: 'model' must be the ONNX file name, got {model!r}")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
        raise DetectionError(f"{path}: 'class_names' must be a non-empty list of strings, got {names!r}")
    if isinstance(imgsz, bool) or not isinstance(imgsz, int) or imgsz < 32 or imgsz % 32:
        raise DetectionError(f"{path}: 'imgsz' must be a positive multiple of 32 (pixels), got {imgsz!r}")
    fmt = raw.get("output_format", "yolov8")
    if fmt not in OUTPUT_FORMATS:
        raise DetectionError(f"{path}: 'output_format' must be one of {OUTPUT_FORMATS}, got {fmt!r}")
    return DetectorInfo(path, model, tuple(names), imgsz, fmt, raw)


class OnnxDetector:
    """A trained detector exported to ONNX, found through its ``detector.json``.

    Parameters
    ----------
    path : path
        The ``.onnx`` file; ``detector.json`` must lie in the same folder and name it in ``model``.
    model : TwinModel, optional
        The object to find (given by :func:`twinspect.detect.create_detector`). With a detector of several
        classes, :meth:`detect` keeps the boxes of the class named as the model (``model.name``); a model the
        detector has no class for is an error. A one-class detector reports its boxes whatever the name.
    config : OnnxDetectorConfig, optional

    Raises
    ------
    DetectionError
        When the ONNX file or ``detector.json`` is missing or malformed, or the network's input is not
        ``(1, 3, imgsz, imgsz)`` / its output not ``(1, 4 + len(class_names), N)``.
    """

    name = "onnx"

    def __init__(self, path: str | os.PathLike[str], model: TwinModel | None = None,
                 config: OnnxDetectorConfig | None = None) -> None:
        self.path = Path(path)
        self.model = model
        self.config = config if config is not None else OnnxDetectorConfig()
        if not self.path.is_file():
            raise DetectionError(f"{self.path}: ONNX model file not found")
        self.info = read_detector_json(self.path.with_name(DETECTOR_JSON))
        if self.info.model != self.path.name:
            raise DetectionError(
                f"{self.info.path}: describes the model {self.info.model!r}, not {self.path.name!r}; "
                f"keep each ONNX file in its own folder with its {DETECTOR_JSON}"
            )
        self._session = _open_session(self.path, self.config.threads, self.config.spinning)
        self._input_name = self._check_io()
        self.class_id: int | None = None  # the class detect() keeps (None: all)
        names = self.info.class_names
        if model is not None and len(names) > 1:
            if model.name not in names:
                raise DetectionError(
                    f"{self.path}: the detector knows the classes {list(names)}, not the model {model.name!r}; "
                    f"train it with this model (train-detector --model, repeatable) or name the model as its class"
                )
            self.class_id = names.index(model.name)

    @property
    def imgsz(self) -> int:
        """Side of the square network input, pixels."""
        return self.info.imgsz

    @property
    def class_names(self) -> tuple[str, ...]:
        return self.info.class_names

    def _check_io(self) -> str:
        inputs, outputs = self._session.get_inputs(), self._session.get_outputs()
        s = self.info.imgsz
        if len(inputs) != 1:
            raise DetectionError(f"{self.path}: expected one input (1, 3, {s}, {s}), got {len(inputs)}")
        shape = list(inputs[0].shape)
        fixed = [d if isinstance(d, int) else None for d in shape]
        if len(shape) != 4 or fixed[1] not in (3, None):
            raise DetectionError(f"{self.path}: input must be NCHW (1, 3, {s}, {s}), got {shape}")
        if (fixed[2] is not None and fixed[2] != s) or (fixed[3] is not None and fixed[3] != s):
            raise DetectionError(
                f"{self.path}: the network input is {shape[2]}x{shape[3]} px but {self.info.path} says imgsz {s}; "
                f"the ONNX file and its {DETECTOR_JSON} do not belong together"
            )
        if "float" not in inputs[0].type:
            raise DetectionError(f"{self.path}: input must be a float tensor, got {inputs[0].type}")
        oshape = list(outputs[0].shape)
        rows = 4 + len(self.info.class_names)
        if len(oshape) != 3 or (isinstance(oshape[1], int) and oshape[1] != rows):
            raise DetectionError(
                f"{self.path}: YOLOv8 output must be (1, {rows}, N) for {len(self.info.class_names)} classes "
                f"(4 box rows + one score per class), got {oshape}"
            )
        return inputs[0].name

    def predict(self, image: np.ndarray) -> OnnxPrediction:
        """Boxes, scores and class ids for an (H, W, 3) uint8 RGB image, plus the time of each step."""
        img = np.asarray(image)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            raise DetectionError(f"image must be (H, W, 3) uint8 RGB, got {img.shape} {img.dtype}")
        cfg = self.config
        t0 = time.perf_counter()
        lb_img, lb = letterbox(img, self.info.imgsz)
        blob = np.ascontiguousarray(lb_img.transpose(2, 0, 1)[None], dtype=np.float32) / np.float32(255.0)
        t1 = time.perf_counter()
        out = self._session.run(None, {self._input_name: blob})[0]
        t2 = time.perf_counter()
        boxes, scores, classes = decode_yolov8(out, cfg.conf_threshold)
        keep = nms(boxes, scores, cfg.iou_threshold, cfg.max_detections, classes=classes)
        boxes = lb.to_original(boxes[keep])
        t3 = time.perf_counter()
        return OnnxPrediction(boxes, scores[keep], classes[keep], 1e3 * (t1 - t0), 1e3 * (t2 - t1), 1e3 * (t3 - t2))

    def detect_image(self, image: np.ndarray) -> list[Detection]:
        """Detections in an (H, W, 3) uint8 RGB image, best first, with rectangular box masks; only the model's
        class when the detector has several (see the class docstring)."""
        pred = self.predict(image)
        h, w = np.asarray(image).shape[:2]
        out = []
        for box, score, cls in zip(pred.boxes_xyxy, pred.scores, pred.class_ids, strict=True):
            if self.class_id is not None and int(cls) != self.class_id:
                continue
            x0, y0, x1, y1 = (int(round(v)) for v in box)
            x0, y0 = min(max(x0, 0), w - 1), min(max(y0, 0), h - 1)
            x1, y1 = min(max(x1, x0 + 1), w), min(max(y1, y0 + 1), h)
            b = (x0, y0, x1, y1)
            out.append(Detection(b, float(score), box_mask(b, (h, w)), self.info.class_names[int(cls)]))
        return out

    def detect(self, frame: RGBDFrame) -> list[Detection]:
        """Detections in the frame's colour image (depth unused), best first, with rectangular box masks."""
        rgb = getattr(frame, "rgb", None)
        if rgb is None:
            raise DetectionError(f"detect needs an RGBDFrame, got {type(frame).__name__}")
        return self.detect_image(rgb)


def _open_session(path: Path, threads: int, spinning: bool):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = int(threads)
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    opts.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types (InvalidProtobuf, Fail, ...)
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DetectionError(f"{path}: not a loadable ONNX model ({msg})") from None
