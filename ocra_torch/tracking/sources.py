"""Frame sources for the tracker: OAK-D (RGB + depth aligned to RGB), webcam, video file, images.

Every source yields :class:`CameraFrame` s (BGR uint8 as OpenCV gives them, time in seconds).
OpenCV is the ``cv2`` of ``opencv-contrib-python``, which MediaPipe brings; the OAK-D
needs ``depthai`` 3.x. Both come with the ``camera`` extra.
"""

from __future__ import annotations

import glob
import time
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import Iterator

import numpy as np

from .depth import CameraIntrinsics
from .estimator import INSTALL_HINT

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")


@dataclass(frozen=True)
class CameraFrame:
    t_s: float  # capture time: seconds from the stream's start (files) or a monotonic clock (cameras)
    bgr: np.ndarray  # (H, W, 3) uint8
    depth_mm: np.ndarray | None = None  # (H, W) uint16 millimetres, aligned to ``bgr`` (0 = no depth)
    intrinsics: CameraIntrinsics | None = None  # of the colour image
    index: int = 0


def _cv2():
    try:
        import cv2
    except ImportError as exc:
        raise ImportError(f"frame sources need OpenCV ({exc}); {INSTALL_HINT}") from None
    return cv2


class FrameSource:
    """Base: iterate for frames; ``close()`` (or a ``with`` block) releases the device."""

    fps: float = 30.0
    name: str = ""

    def __iter__(self) -> Iterator[CameraFrame]:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self) -> "FrameSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class VideoFileSource(FrameSource):
    """A video file; ``t_s = index / fps``. ``realtime`` paces the frames at the file's rate."""

    def __init__(self, path: str | Path, realtime: bool = False, loop: bool = False) -> None:
        cv2 = _cv2()
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"video file not found: {self.path}")
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise ValueError(f"OpenCV cannot open the video {self.path} (unknown codec or not a video)")
        fps = float(self._cap.get(cv2.CAP_PROP_FPS))
        self.fps = fps if fps > 0 else 30.0
        self.realtime, self.loop, self.name = realtime, loop, str(self.path)

    def __iter__(self) -> Iterator[CameraFrame]:
        cv2 = _cv2()
        k, t0 = 0, time.monotonic()
        while self._cap is not None:
            ok, bgr = self._cap.read()
            if not ok:
                if not self.loop or k == 0:
                    return
                self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                continue
            t_s = k / self.fps
            if self.realtime:
                time.sleep(max(0.0, t0 + t_s - time.monotonic()))
            yield CameraFrame(t_s, bgr, index=k)
            k += 1

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class WebcamSource(FrameSource):
    """A V4L2 / USB camera by index; times from a monotonic clock."""

    def __init__(self, device: int = 0, width: int = 1280, height: int = 720, fps: float = 30.0) -> None:
        cv2 = _cv2()
        self._cap = cv2.VideoCapture(device)
        if not self._cap.isOpened():
            raise RuntimeError(f"no webcam at index {device}; check the camera is connected (ls /dev/video*)")
        self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self._cap.set(cv2.CAP_PROP_FPS, fps)
        self.fps, self.name = fps, f"webcam:{device}"

    def __iter__(self) -> Iterator[CameraFrame]:
        k = 0
        while self._cap is not None:
            ok, bgr = self._cap.read()
            if not ok:
                raise RuntimeError(f"{self.name}: the camera stopped delivering frames")
            yield CameraFrame(time.monotonic(), bgr, index=k)
            k += 1

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class ImageFilesSource(FrameSource):
    """Still images in order, one frame each at ``fps`` (for tests and single photos)."""

    def __init__(self, paths: list[str | Path], fps: float = 1.0) -> None:
        self.paths = [Path(p) for p in paths]
        if not self.paths:
            raise ValueError("no images given")
        missing = [str(p) for p in self.paths if not p.is_file()]
        if missing:
            raise FileNotFoundError(f"image file(s) not found: {missing}")
        self.fps, self.name = fps, f"{len(self.paths)} image(s)"

    def __iter__(self) -> Iterator[CameraFrame]:
        cv2 = _cv2()
        for k, p in enumerate(self.paths):
            bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if bgr is None:
                raise ValueError(f"OpenCV cannot read the image {p}")
            yield CameraFrame(k / self.fps, bgr, index=k)


class OakdSource(FrameSource):
    """Luxonis OAK-D through depthai v3: colour (CAM_A) and stereo depth aligned to it.

    The depth map is scaled to the colour size, so pixel (u, v) of both images is the same
    ray; the intrinsics are the colour camera's at that size, read from the device's
    calibration. ``depth=False`` gives colour only (an OAK without stereo cameras).
    """

    def __init__(self, width: int = 1280, height: int = 720, fps: float = 30.0, depth: bool = True) -> None:
        try:
            import depthai as dai
        except ImportError as exc:
            raise ImportError(f"the OAK-D source needs depthai 3.x ({exc}); {INSTALL_HINT}") from None
        self._dai = dai
        self.fps, self.name, self.with_depth = fps, "oakd", depth
        rgb_socket = dai.CameraBoardSocket.CAM_A
        pipeline = dai.Pipeline()
        cam = pipeline.create(dai.node.Camera).build(rgb_socket)
        rgb_out = cam.requestOutput((width, height), dai.ImgFrame.Type.BGR888i, fps=fps)
        if depth:
            left = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_B)
            right = pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_C)
            stereo = pipeline.create(dai.node.StereoDepth).build(
                left.requestOutput((640, 400), fps=fps), right.requestOutput((640, 400), fps=fps)
            )
            stereo.setDepthAlign(rgb_socket)  # depth in the colour camera's view ...
            stereo.setOutputSize(width, height)  # ... at the colour image's size
            sync = pipeline.create(dai.node.Sync)
            sync.setSyncThreshold(timedelta(seconds=0.5 / fps))
            rgb_out.link(sync.inputs["rgb"])
            stereo.depth.link(sync.inputs["depth"])
            self._queue = sync.out.createOutputQueue(maxSize=2, blocking=False)
        else:
            self._queue = rgb_out.createOutputQueue(maxSize=2, blocking=False)
        pipeline.start()
        self._pipeline = pipeline
        calib = pipeline.getDefaultDevice().readCalibration()
        M = np.array(calib.getCameraIntrinsics(rgb_socket, width, height))
        self.intrinsics = CameraIntrinsics(float(M[0, 0]), float(M[1, 1]), float(M[0, 2]), float(M[1, 2]), width, height)

    def __iter__(self) -> Iterator[CameraFrame]:
        k = 0
        while self._pipeline is not None and self._pipeline.isRunning():
            msg = self._queue.get()
            if self.with_depth:
                bgr, depth = msg["rgb"].getCvFrame(), msg["depth"].getFrame()
            else:
                bgr, depth = msg.getCvFrame(), None
            yield CameraFrame(time.monotonic(), bgr, depth, self.intrinsics, k)
            k += 1

    def close(self) -> None:
        if self._pipeline is not None:
            self._pipeline.stop()
            self._pipeline = None


def open_source(spec: str, realtime: bool = False, loop: bool = False, fps: float = 1.0) -> FrameSource:
    """A source from a short spec: ``webcam`` / ``webcam:N``, ``oakd`` / ``oakd:rgb`` (no depth),
    a video file, an image file, a folder of images or a glob (``shots/*.jpg``).
    ``realtime`` and ``loop`` apply to video files, ``fps`` to images."""
    if spec == "webcam" or spec.startswith("webcam:"):
        return WebcamSource(int(spec.split(":", 1)[1]) if ":" in spec else 0)
    if spec in ("oakd", "oakd:rgb"):
        return OakdSource(depth=spec == "oakd")
    p = Path(spec)
    if p.is_dir():
        images = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
        return ImageFilesSource(images, fps)
    if any(c in spec for c in "*?["):
        return ImageFilesSource(sorted(glob.glob(spec)), fps)
    if p.suffix.lower() in IMAGE_SUFFIXES:
        return ImageFilesSource([p], fps)
    if p.is_file():
        return VideoFileSource(p, realtime=realtime, loop=loop)
    raise ValueError(
        f"unknown frame source {spec!r}: give 'webcam', 'webcam:N', 'oakd', 'oakd:rgb', a video file, "
        "an image, a folder of images or a glob"
    )
