"""Offline phase (paper §3.1, Fig. 1): train a YOLO detector on synthetic images of the CAD model, export ONNX.

Needs the ``train`` extra (``pip install 'twinspect[train]'``: torch, torchvision, ultralytics, onnx; ultralytics
is AGPL-3.0). Everything runs offline: the network is built from its model YAML (no pretrained weights),
ultralytics' config folder lives in the output folder with a bundled font in place of the Arial.ttf it would
download, plots and telemetry are off, and the ONNX export is not simplified (onnxslim not needed).

Output folder::

    OUT/detector.onnx  OUT/detector.json          the detector (see twinspect.detect.onnx)
    OUT/dataset/                                  the YOLO dataset (twinspect.train.yolo_dataset)
    OUT/runs/train/{weights/best.pt, results.csv, args.yaml}
    OUT/ultralytics/                              YOLO_CONFIG_DIR (Ultralytics/settings.json, font)
"""

from __future__ import annotations

import logging
import os
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from twinspect.cad.model import TwinModel
from twinspect.core.errors import BackendUnavailableError, TwinspectError
from twinspect.io.atomic import write_json
from twinspect.train.randomize import RandomizationConfig
from twinspect.train.yolo_dataset import YoloDataset, class_names, write_yolo_dataset

__all__ = ["TrainConfig", "TrainResult", "train_detector", "export_onnx", "write_detector_json", "TRAIN_EXTRA_HINT"]

log = logging.getLogger(__name__)

TRAIN_EXTRA_HINT = "install the 'train' extra: pip install 'twinspect[train]' (torch, torchvision, ultralytics, onnx)"


@dataclass(frozen=True)
class TrainConfig:
    """How to train.

    Parameters
    ----------
    images : int
        Synthetic images to render (train + val).
    epochs : int
    imgsz : int
        Square network input in pixels (multiple of 32); the images are stored with this long side.
    batch : int
    seed : int
        Seeds the renders and ultralytics.
    architecture : str
        An ultralytics model YAML (``yolov8n.yaml``, ``yolo11n.yaml``, ...); trained from scratch.
    init_weights : str or None
        Start from these weights instead of from scratch: an earlier ``train-detector`` run's
        ``runs/train/weights/best.pt`` (or ``last.pt``), to train it longer or on new images. Its architecture
        replaces ``architecture``; with other classes its head is trained anew.
    val_fraction : float
        Share of the images held out for ultralytics' validation.
    workers : int
        Dataloader worker processes.
    device : str
        ``"cpu"``, ``"0"`` (first CUDA GPU), ...
    opset : int
        ONNX opset of the export.
    warmup_epochs : float
    close_mosaic : int or None
        Train the last N epochs without mosaic (None: a quarter of the epochs, rounded down).
    cache : bool
        Keep the decoded images in RAM.
    render_workers : int
        Processes rendering the images (1 = in the calling process).
    threads : int
        torch threads for training (0 = torch's default, one per core).
    time_limit_h : float or None
        Wall-time budget of training in hours: ultralytics then re-plans the epochs after the first one and
        stops when the budget is spent (``epochs`` is only the first plan).
    class_name : str or None
        Class label of a single model (default: the model's name; several models are named by their names).
    randomization : RandomizationConfig
    """

    images: int = 1000
    epochs: int = 10
    imgsz: int = 320
    batch: int = 16
    seed: int = 0
    architecture: str = "yolov8n.yaml"
    init_weights: str | None = None
    val_fraction: float = 0.05
    workers: int = 2
    device: str = "cpu"
    opset: int = 17
    warmup_epochs: float = 1.0
    close_mosaic: int | None = None
    cache: bool = True
    render_workers: int = 2
    threads: int = 0
    time_limit_h: float | None = None
    class_name: str | None = None
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)

    def __post_init__(self) -> None:
        if self.images < 2:
            raise TwinspectError(f"images must be >= 2 (train + val), got {self.images}")
        if self.epochs < 1:
            raise TwinspectError(f"epochs must be >= 1, got {self.epochs}")
        if self.imgsz < 32 or self.imgsz % 32:
            raise TwinspectError(f"imgsz must be a positive multiple of 32 (the network stride), got {self.imgsz}")
        if self.time_limit_h is not None and self.time_limit_h <= 0:
            raise TwinspectError(f"time_limit_h must be > 0 hours, got {self.time_limit_h}")
        if self.batch < 1:
            raise TwinspectError(f"batch must be >= 1, got {self.batch}")
        if not self.architecture.endswith((".yaml", ".yml")):
            raise TwinspectError(
                f"architecture must be an ultralytics model YAML such as 'yolov8n.yaml' (training starts from "
                f"scratch, no pretrained weights), got {self.architecture!r}"
            )
        if self.init_weights is not None and not Path(self.init_weights).is_file():
            raise TwinspectError(f"init_weights {self.init_weights}: file not found (expected an earlier run's "
                                 f"runs/train/weights/best.pt)")

    @property
    def effective_close_mosaic(self) -> int:
        return self.epochs // 4 if self.close_mosaic is None else self.close_mosaic


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train_detector` produced, with wall times in seconds."""

    onnx_path: Path
    detector_json: Path
    dataset: YoloDataset
    weights: Path
    render_s: float
    train_s: float
    export_s: float
    val_metrics: dict
    epochs_run: int = 0


def _import_ultralytics(config_dir: Path, verbose: bool = True):
    """Import ultralytics offline, its config folder in ``config_dir`` (env vars it reads at import time)."""
    if "ultralytics" not in sys.modules:
        config_dir.mkdir(parents=True, exist_ok=True)
        os.environ["YOLO_CONFIG_DIR"] = str(config_dir)
        os.environ["YOLO_OFFLINE"] = "1"
        os.environ["YOLO_AUTOINSTALL"] = "false"
        os.environ["YOLO_VERBOSE"] = "true" if verbose else "false"
    try:
        import torch  # noqa: F401
        import ultralytics
        from ultralytics.utils import SETTINGS, USER_CONFIG_DIR
    except ImportError as exc:
        missing = exc.name or "ultralytics"
        raise BackendUnavailableError(f"training a detector needs {missing}: {TRAIN_EXTRA_HINT}") from exc
    if config_dir.resolve() not in Path(USER_CONFIG_DIR).resolve().parents:
        log.warning("ultralytics was imported before training: it keeps its config folder %s", USER_CONFIG_DIR)
    else:
        SETTINGS.update({"sync": False, "runs_dir": str(config_dir.parent / "runs"),
                         "weights_dir": str(config_dir / "weights"), "datasets_dir": str(config_dir.parent),
                         **{k: False for k in ("clearml", "comet", "dvc", "mlflow", "raytune", "tensorboard", "wandb",
                                               "vscode_msg", "openvino_msg") if k in SETTINGS}})
    _install_font(Path(USER_CONFIG_DIR))
    return ultralytics


def _install_font(config_dir: Path) -> None:
    """Put matplotlib's DejaVu Sans where ultralytics looks for Arial.ttf, so it never downloads a font."""
    import matplotlib

    src = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
    for name in ("Arial.ttf", "Arial.Unicode.ttf"):
        dst = config_dir / name
        if not dst.exists() and src.is_file():
            config_dir.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dst)


def export_onnx(weights: str | os.PathLike[str], imgsz: int, opset: int = 17) -> Path:
    """Export ultralytics weights (``best.pt``) to ONNX beside them: static (1, 3, imgsz, imgsz) input, no NMS.

    The exported graph outputs (1, 4 + nc, N): box centre, size (input pixels) and class scores per anchor.
    """
    from ultralytics import YOLO

    # nms left at its default (None in ultralytics 8.4): the one-to-many head without NMS, (1, 4 + nc, N), also
    # for NMS-free models (YOLO26); nms=False would select their one-to-one (1, 300, 6) output
    out = YOLO(str(weights)).export(format="onnx", imgsz=imgsz, opset=opset, simplify=False, dynamic=False,
                                    device="cpu", verbose=False)
    return Path(out)


def write_detector_json(path: str | os.PathLike[str], onnx_name: str, class_names: list[str], imgsz: int,
                        extra: dict) -> Path:
    """Write the ``detector.json`` that :class:`twinspect.detect.onnx.OnnxDetector` reads."""
    from twinspect.detect.onnx import DETECTOR_FORMAT

    doc = {
        "format": DETECTOR_FORMAT, "format_version": 1, "model": onnx_name, "output_format": "yolov8",
        "class_names": list(class_names), "imgsz": int(imgsz),
        "input": {"layout": "NCHW", "channels": "RGB", "scale": "1/255", "letterbox_fill": 114,
                  "shape": [1, 3, int(imgsz), int(imgsz)]},
        **extra,
    }
    return write_json(path, doc)


def _fit_and_export(job: dict, report) -> dict:
    """Train and export (runs in a fresh process); ``report(kind, *values)`` sends progress to the parent."""
    out = Path(job["out"])
    cfg: TrainConfig = job["config"]
    ultralytics = _import_ultralytics(out / "ultralytics", job["verbose"])
    import torch
    from ultralytics import YOLO

    if job["threads"]:
        torch.set_num_threads(job["threads"])
    yolo = YOLO(cfg.init_weights or cfg.architecture, task="detect")
    yolo.add_callback("on_fit_epoch_end", lambda tr: report("train", min(tr.epoch + 1, tr.epochs), tr.epochs))
    t0 = time.perf_counter()
    yolo.train(
        data=job["data_yaml"], epochs=cfg.epochs, imgsz=cfg.imgsz, batch=cfg.batch, workers=cfg.workers,
        device=cfg.device, project=str(out / "runs"), name="train", exist_ok=True, seed=cfg.seed,
        deterministic=True, pretrained=cfg.init_weights is not None, amp=False, plots=False,
        cache="ram" if cfg.cache else False,
        close_mosaic=cfg.effective_close_mosaic, warmup_epochs=cfg.warmup_epochs, single_cls=job["n_classes"] == 1,
        verbose=job["verbose"], patience=max(cfg.epochs, 10), time=cfg.time_limit_h,
    )
    train_s = time.perf_counter() - t0
    trainer: Any = yolo.trainer  # set by train(); ultralytics initialises the attribute to None, untyped
    weights = Path(trainer.best if Path(trainer.best).is_file() else trainer.last)
    metrics = {str(k): round(float(v), 5) for k, v in (getattr(trainer, "metrics", None) or {}).items()}
    t0 = time.perf_counter()
    onnx_file = export_onnx(weights, cfg.imgsz, cfg.opset)
    return {"weights": str(weights), "onnx": str(onnx_file), "train_s": train_s,
            "epochs_run": int(getattr(trainer, "epoch", cfg.epochs - 1)) + 1,
            "export_s": time.perf_counter() - t0, "val_metrics": metrics,
            "ultralytics_version": ultralytics.__version__, "torch_version": torch.__version__}


def _child_main(job: dict, queue) -> None:
    sys.stdout.flush()
    os.dup2(2, 1)  # ultralytics logs on stdout: send it to stderr, keep the caller's stdout for its own output
    try:
        queue.put(("result", _fit_and_export(job, lambda *msg: queue.put(msg))))
    except BaseException as exc:  # report everything to the parent, which raises it as a TwinspectError
        kind = "missing" if isinstance(exc, BackendUnavailableError) else "error"
        queue.put((kind, f"{type(exc).__name__}: {exc}"))


def _run_child(job: dict, progress) -> dict:
    """Run :func:`_fit_and_export` in a spawned interpreter and relay its progress.

    A fresh process keeps torch (and triton, which crashes when loaded after Mesa's llvmpipe, i.e. after any
    render in this process), ultralytics' environment variables and its threads out of the caller.
    """
    import multiprocessing as mp
    import queue as queue_mod

    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    proc = ctx.Process(target=_child_main, args=(job, q), name="twinspect-train")
    proc.start()
    try:
        while True:
            try:
                msg = q.get(timeout=0.5)
            except queue_mod.Empty:
                if not proc.is_alive():
                    raise TwinspectError(
                        f"the training process died with exit code {proc.exitcode} before it reported a result"
                    ) from None
                continue
            kind = msg[0]
            if kind == "train" and progress:
                progress("train", *msg[1:])
            elif kind == "result":
                return msg[1]
            elif kind == "missing":
                raise BackendUnavailableError(msg[1])
            elif kind == "error":
                raise TwinspectError(f"training failed: {msg[1]}")
    finally:
        proc.join(timeout=30)
        if proc.is_alive():
            proc.terminate()
            proc.join()


def train_detector(model: TwinModel | Sequence[TwinModel], out_dir: str | os.PathLike[str],
                   config: TrainConfig | None = None, progress=None, verbose: bool = True) -> TrainResult:
    """Render a synthetic dataset of ``model``, train YOLO on it from scratch, export ``detector.onnx``.

    Several models train one detector with one class per model, named by the models' names (what
    :class:`~twinspect.detect.onnx.OnnxDetector` matches the inspected model against).

    Rendering runs in ``config.render_workers`` spawned processes (or here when 1); training and export in one
    spawned process (torch is never imported here). The exported file is checked with onnxruntime.

    Parameters
    ----------
    model : TwinModel or sequence of TwinModel
        The CAD model (assembly) to detect, or several (one class each).
    out_dir : path
        Output folder (created); see the module docstring for its layout.
    config : TrainConfig, optional
    progress : callable, optional
        ``progress(label, done, total)`` for the render (``"render"``) and the epochs (``"train"``).
    verbose : bool
        Let ultralytics log its training progress (to this process' stdout).

    Raises
    ------
    BackendUnavailableError
        When torch/ultralytics are not installed.
    TwinspectError
        When training or export fails.
    """
    from twinspect.detect.onnx import OnnxDetector

    cfg = config if config is not None else TrainConfig()
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    _check_train_extra()
    models = [model] if isinstance(model, TwinModel) else list(model)
    names = class_names(models, cfg.class_name if len(models) == 1 and cfg.class_name else None)
    dataset = write_yolo_dataset(out / "dataset", models, cfg.images, cfg.imgsz, seed=cfg.seed,
                                 config=cfg.randomization, val_fraction=cfg.val_fraction, class_name=names,
                                 workers=cfg.render_workers, progress=progress)
    log.info("rendered %d images in %.1f s", cfg.images, dataset.render_s)

    job = {"out": str(out), "config": cfg, "data_yaml": str(dataset.data_yaml), "verbose": verbose,
           "threads": cfg.threads, "n_classes": len(names)}
    fit = _run_child(job, progress)
    onnx_path = out / "detector.onnx"
    shutil.copyfile(fit["onnx"], onnx_path)
    params = asdict(cfg)
    params["close_mosaic"] = cfg.effective_close_mosaic
    det_json = write_detector_json(out / "detector.json", onnx_path.name, names, cfg.imgsz, {
        "architecture": cfg.architecture,
        "onnx_opset": cfg.opset,
        "ultralytics_version": fit["ultralytics_version"],
        "torch_version": fit["torch_version"],
        "created_utc": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "cad_model": models[0].name if len(models) == 1 else [m.name for m in models],
        "dataset": {"path": str(dataset.root), "n_train": dataset.n_train, "n_val": dataset.n_val,
                    "synthetic": True},
        "training": params,
        "wall_time_s": {"render": round(dataset.render_s, 1), "train": round(fit["train_s"], 1),
                        "export": round(fit["export_s"], 1)},
        "synthetic_val_metrics": fit["val_metrics"],
        "epochs_run": fit["epochs_run"],
        "weights": fit["weights"],
    })
    OnnxDetector(onnx_path)  # raises a DetectionError if the export does not match detector.json
    return TrainResult(onnx_path, det_json, dataset, Path(fit["weights"]), dataset.render_s, fit["train_s"],
                       fit["export_s"], fit["val_metrics"], fit["epochs_run"])


def _check_train_extra() -> None:
    """Fail early (before rendering) when the training dependencies are not installed; imports nothing."""
    import importlib.util

    for name in ("torch", "torchvision", "ultralytics", "onnx"):
        if importlib.util.find_spec(name) is None:
            raise BackendUnavailableError(f"training a detector needs the package {name!r}: {TRAIN_EXTRA_HINT}")
