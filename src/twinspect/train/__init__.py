"""Offline phase: domain-randomised synthetic images of the CAD model and YOLO training (extra ``train``).

Importing this package needs neither torch nor ultralytics; :func:`train_detector` imports them when called.
"""

from twinspect.train.randomize import DomainRandomizer, RandomizationConfig, SyntheticSample, mask_box
from twinspect.train.yolo import TrainConfig, TrainResult, train_detector
from twinspect.train.yolo_dataset import YoloDataset, write_yolo_dataset

__all__ = [
    "DomainRandomizer",
    "RandomizationConfig",
    "SyntheticSample",
    "TrainConfig",
    "TrainResult",
    "YoloDataset",
    "mask_box",
    "train_detector",
    "write_yolo_dataset",
]
