"""Intel RealSense D455 as an :class:`~flyanchor.hardware.protocols.RgbdSource` through pyrealsense2,
live or from a recording.

Streams: depth ``z16`` and colour ``rgb8`` at ``width`` × ``height`` (default 848 × 480) and
``fps`` (default 30). Alignment: by default the depth frame is reprojected onto the *colour* pixel
grid with ``rs.align(rs.stream.color)`` — the detector finds boxes in the colour image and the
recognition reads depth inside the same boxes, so both must share a grid; the reported intrinsics are
then the colour stream's. ``align_to="depth"`` aligns colour onto the depth grid instead (no depth
holes from reprojection; colour borders may be empty). The lens distortion coefficients are kept in
:attr:`RealSenseD455Source.distortion` but not applied (the recognition uses a pinhole model; the
D455 colour stream's distortion is small). When both streams already share one grid (equal
intrinsics, identity extrinsics — e.g. a recording of frames that were aligned before recording) no
reprojection is done: ``rs.align`` would resample the depth and leave holes even then.

Depth: raw ``uint16`` × the device's depth scale (``first_depth_sensor().get_depth_scale()``,
metres per unit, D455 default 0.001) → ``float32`` metres, 0 = invalid. Timestamps: the depth frame's
``get_timestamp()`` [ms] / 1000 (device clock; domain in :attr:`RealSenseD455Source.timestamp_domain`).
Depth and colour whose timestamps differ by more than half a frame period are not paired (counted in
:attr:`RealSenseD455Source.unpaired`).

Recordings: ``bag_path`` plays a file back through the same pipeline
(``config.enable_device_from_file(path, repeat_playback=False)``, not real time by default, so no
frame is dropped). pyrealsense2 2.59 *reads* legacy ROS1 ``.bag`` files and ROS2 ``.db3`` files but
*records* only ``.db3``: ``rs.recorder("x.bag", device)`` raises ``RuntimeError: Output file must have
.db3 extension``. :func:`write_recording` writes simulated frames through a pyrealsense2 software
device and its recorder (used by the tests to exercise the playback path without a camera).

pyrealsense2 needs the Debian package ``libusb-1.0-0`` to import; it is imported lazily, so the rest
of flyanchor works without it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flyanchor.sensors import CameraIntrinsics, RgbdFrame
from flyanchor.validate import check_int_at_least, check_positive

__all__ = ["NotStartedError", "RealSenseD455Source", "import_pyrealsense2", "list_realsense_devices", "write_recording"]


class NotStartedError(RuntimeError, AttributeError):
    """A property that comes from the device was read before :meth:`RealSenseD455Source.start`.

    (Also an AttributeError, so that ``isinstance(source, RgbdSource)`` is simply False before start on
    Python 3.11, whose protocol check reads properties with ``hasattr``.)"""


def import_pyrealsense2() -> Any:
    """Import pyrealsense2, or ImportError saying how to install it."""
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise ImportError(
            f"pyrealsense2 is not usable ({exc}); install it with `pip install pyrealsense2` "
            "(it needs the Debian package libusb-1.0-0)"
        ) from exc
    return rs


def list_realsense_devices() -> list[dict[str, str]]:
    """Connected RealSense devices: ``name``, ``serial``, ``firmware``, ``usb`` of each (may be empty)."""
    rs = import_pyrealsense2()
    out = []
    for dev in rs.context().query_devices():
        info = {}
        for key, ci in (("name", rs.camera_info.name), ("serial", rs.camera_info.serial_number),
                        ("firmware", rs.camera_info.firmware_version), ("usb", rs.camera_info.usb_type_descriptor)):
            info[key] = dev.get_info(ci) if dev.supports(ci) else ""
        out.append(info)
    return out


def _intrinsics_from_rs(intr: Any) -> CameraIntrinsics:
    return CameraIntrinsics(width=int(intr.width), height=int(intr.height), fx=float(intr.fx), fy=float(intr.fy),
                            cx=float(intr.ppx), cy=float(intr.ppy))


class RealSenseD455Source:
    """A D455 (``serial``, or the only one connected when None) or a recording (``bag_path``).

    ``pose_provider(t_s) -> T_world_camera`` (4, 4) gives each frame's optical-frame pose (e.g.
    ``T_world_cubix(t) @ T_cubix_camera``); default: identity (poses in the camera's own frame).
    ``timeout_ms``: longest wait of one :meth:`read` for the next frame set. ``real_time``: pace
    playback at the recording's rate (False: as fast as :meth:`read` consumes frames).
    """

    def __init__(self, serial: str | None = None, width: int = 848, height: int = 480, fps: int = 30,
                 bag_path: str | Path | None = None, *, align_to: str = "color",
                 pose_provider: Callable[[float], NDArray[np.float64]] | None = None,
                 timeout_ms: int = 1000, real_time: bool = False) -> None:
        self.serial = serial
        self.width = check_int_at_least("width", width, 1)
        self.height = check_int_at_least("height", height, 1)
        self.fps = check_int_at_least("fps", fps, 1)
        if align_to not in ("color", "depth"):
            raise ValueError(f"align_to must be 'color' or 'depth', got {align_to!r}")
        self.align_to = align_to
        self.bag_path = None if bag_path is None else Path(bag_path)
        if self.bag_path is not None and not self.bag_path.is_file():
            raise ValueError(f"bag_path {str(self.bag_path)!r} is not a file")
        self.pose_provider = pose_provider
        self.timeout_ms = check_int_at_least("timeout_ms", timeout_ms, 1)
        self.real_time = bool(real_time)
        self.unpaired = 0
        self.frames_read = 0
        self.timestamp_domain: str | None = None
        self.distortion: tuple[str, list[float]] | None = None
        self._rs: Any = None
        self._pipe: Any = None
        self._align: Any = None
        self._intrinsics: CameraIntrinsics | None = None
        self._depth_scale: float | None = None
        self._last_pair: tuple[int, int] | None = None
        self._playback: Any = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Open the device or the recording and start streaming; RuntimeError names what failed."""
        if self._pipe is not None:
            return
        rs = self._rs = import_pyrealsense2()
        cfg = rs.config()
        if self.bag_path is not None:
            cfg.enable_device_from_file(str(self.bag_path), repeat_playback=False)
        else:
            devices = rs.context().query_devices()
            serials = [d.get_info(rs.camera_info.serial_number) for d in devices
                       if d.supports(rs.camera_info.serial_number)]
            if not serials:
                raise RuntimeError(f"cannot start D455 {self.serial or '(any)'}: no RealSense device is connected")
            if self.serial and self.serial not in serials:
                raise RuntimeError(f"cannot start D455 {self.serial}: not found (connected: {', '.join(serials)})")
            if self.serial:
                cfg.enable_device(self.serial)
            cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
            cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        pipe = rs.pipeline()
        try:
            profile = pipe.start(cfg)
        except RuntimeError as exc:
            what = f"recording {str(self.bag_path)!r}" if self.bag_path else f"D455 {self.serial or '(any)'}"
            raise RuntimeError(f"cannot start {what}: {exc}") from exc
        device = profile.get_device()
        if self.bag_path is not None:
            self._playback = device.as_playback()
            self._playback.set_real_time(self.real_time)
        self._depth_scale = float(device.first_depth_sensor().get_depth_scale())
        target = rs.stream.color if self.align_to == "color" else rs.stream.depth
        vsp = profile.get_stream(target).as_video_stream_profile()
        intr = vsp.get_intrinsics()
        self._intrinsics = _intrinsics_from_rs(intr)
        self.distortion = (str(intr.model), [float(c) for c in intr.coeffs])
        self.fps = int(vsp.fps()) or self.fps
        self._align = None if self._same_grid(profile) else rs.align(target)
        self._pipe = pipe

    def _same_grid(self, profile: Any) -> bool:
        """True when depth and colour already share one pixel grid (equal intrinsics, identity
        extrinsics), as in a recording of aligned frames: then no reprojection is done (``rs.align``
        would still resample and leave holes)."""
        rs = self._rs
        d = profile.get_stream(rs.stream.depth).as_video_stream_profile()
        c = profile.get_stream(rs.stream.color).as_video_stream_profile()
        di, ci = d.get_intrinsics(), c.get_intrinsics()
        same_k = (di.width, di.height) == (ci.width, ci.height) and all(
            abs(a - b) < 1e-6 for a, b in ((di.fx, ci.fx), (di.fy, ci.fy), (di.ppx, ci.ppx), (di.ppy, ci.ppy)))
        if not same_k or any(abs(x) > 1e-9 for x in list(di.coeffs) + list(ci.coeffs)):
            return False
        try:
            ext = d.get_extrinsics_to(c)
        except RuntimeError:
            return False
        return bool(np.allclose(np.asarray(ext.rotation), np.eye(3).ravel(), atol=1e-9)
                    and np.allclose(np.asarray(ext.translation), 0.0, atol=1e-9))

    @property
    def aligned_by_reprojection(self) -> bool:
        """True when ``rs.align`` reprojects one stream onto the other (False: already one grid)."""
        return self._align is not None

    def stop(self) -> None:
        """Stop streaming (idempotent)."""
        if self._pipe is not None:
            try:
                self._pipe.stop()
            finally:
                self._pipe = None
                self._playback = None

    def __enter__(self) -> "RealSenseD455Source":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ properties
    @property
    def intrinsics(self) -> CameraIntrinsics:
        """Intrinsics [px] of the aligned images (RuntimeError before :meth:`start`)."""
        if self._intrinsics is None:
            raise NotStartedError("start() the source first: intrinsics come from the device")
        return self._intrinsics

    @property
    def depth_scale_m(self) -> float | None:
        """Metres per raw depth unit, from the device (None before :meth:`start`)."""
        return self._depth_scale

    @property
    def finished(self) -> bool:
        """True once a recording has played to its end (always False for a live camera)."""
        if self._playback is None or self._rs is None:
            return False
        return self._playback.current_status() == self._rs.playback_status.stopped

    # ------------------------------------------------------------------ frames
    def read(self) -> RgbdFrame | None:
        """The next aligned frame, or None when none arrives within ``timeout_ms`` (or at the end of a
        recording). At most 4 frame sets are examined per call."""
        if self._pipe is None:
            raise RuntimeError("start() the source first")
        rs = self._rs
        half_period_ms = 500.0 / self.fps
        for _ in range(4):
            # at the end of a recording only drain what is already queued (no full time-out)
            wait_ms = min(self.timeout_ms, 100) if self.finished else self.timeout_ms
            ok, frames = self._pipe.try_wait_for_frames(wait_ms)
            if not ok:
                return None
            if self._align is not None:
                frames = self._align.process(frames)
            depth, color = frames.get_depth_frame(), frames.get_color_frame()
            if not depth or not color:
                self.unpaired += 1
                continue
            pair = (int(depth.get_frame_number()), int(color.get_frame_number()))
            if pair == self._last_pair:
                continue
            t_depth_ms, t_color_ms = float(depth.get_timestamp()), float(color.get_timestamp())
            if abs(t_depth_ms - t_color_ms) > half_period_ms:
                self.unpaired += 1
                continue
            self._last_pair = pair
            raw = np.asanyarray(depth.get_data())
            depth_m = (raw.astype(np.float32) * np.float32(self._depth_scale)).astype(np.float32)
            rgb = np.array(np.asanyarray(color.get_data()), dtype=np.uint8, copy=True)
            if color.get_profile().format() == rs.format.bgr8:
                rgb = rgb[:, :, ::-1].copy()
            if rgb.shape[:2] != depth_m.shape:
                self.unpaired += 1
                continue
            t_s = t_depth_ms / 1000.0
            self.timestamp_domain = str(depth.get_frame_timestamp_domain())
            T = np.eye(4) if self.pose_provider is None else np.asarray(self.pose_provider(t_s), dtype=np.float64)
            self.frames_read += 1
            K = self.intrinsics
            if depth_m.shape != K.shape:
                K = CameraIntrinsics(width=depth_m.shape[1], height=depth_m.shape[0], fx=K.fx, fy=K.fy, cx=K.cx, cy=K.cy)
            return RgbdFrame(rgb=rgb, depth_m=depth_m, timestamp_s=t_s, T_world_camera=T, intrinsics=K)
        return None


def write_recording(path: str | Path, frames: Iterable[RgbdFrame], *, depth_scale_m: float = 0.001,
                    fps: int = 30, depth_to_color_m: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> int:
    """Record aligned RGB-D frames through a pyrealsense2 software device (sensors "Stereo Module"
    with ``z16`` depth and ``depth_units`` = ``depth_scale_m``, "RGB Camera" with ``rgb8``, identity
    extrinsics) into ``path``; returns the number of frames written.

    All frames must share one intrinsics (the first frame's). Depth [m] is quantised to
    ``round(depth / depth_scale_m)`` uint16 units (values above 65535 units become 0 = invalid).
    ValueError if this pyrealsense2 cannot record to ``path`` (2.59 records ``.db3`` only).
    ``depth_to_color_m`` [m]: translation registered as the depth→colour extrinsics (default 0: the
    streams share a grid; non-zero makes playback reproject depth with ``rs.align``).
    """
    rs = import_pyrealsense2()
    scale = check_positive("depth_scale_m", depth_scale_m)
    rate = check_int_at_least("fps", fps, 1)
    frames = list(frames)
    if not frames:
        raise ValueError("frames must contain at least one RgbdFrame")
    K = frames[0].intrinsics
    W, H = K.width, K.height
    intr = rs.intrinsics()
    intr.width, intr.height = W, H
    intr.fx, intr.fy, intr.ppx, intr.ppy = K.fx, K.fy, K.cx, K.cy
    intr.model = rs.distortion.none
    intr.coeffs = [0.0] * 5

    def stream(kind: Any, uid: int, fmt: Any, bpp: int) -> Any:
        s = rs.video_stream()
        s.type, s.index, s.uid = kind, 0, uid
        s.width, s.height, s.fps, s.bpp, s.fmt = W, H, rate, bpp, fmt
        s.intrinsics = intr
        return s

    dev = rs.software_device()
    depth_sensor = dev.add_sensor("Stereo Module")
    color_sensor = dev.add_sensor("RGB Camera")
    depth_profile = depth_sensor.add_video_stream(stream(rs.stream.depth, 0, rs.format.z16, 2), True)
    color_profile = color_sensor.add_video_stream(stream(rs.stream.color, 1, rs.format.rgb8, 3), True)
    depth_sensor.add_read_only_option(rs.option.depth_units, float(scale))
    identity = rs.extrinsics()
    identity.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    identity.translation = [float(v) for v in depth_to_color_m]
    depth_profile.register_extrinsics_to(color_profile, identity)
    dev.register_info(rs.camera_info.name, "flyanchor software D455")
    dev.register_info(rs.camera_info.serial_number, "000000000000")
    try:
        recorder = rs.recorder(str(path), dev)
    except RuntimeError as exc:
        raise ValueError(f"pyrealsense2 {getattr(rs, '__version__', '?')} cannot record to {str(path)!r}: {exc}") from exc
    queue = rs.frame_queue(len(frames) * 2 + 4)
    keep: list[Any] = []  # pixel buffers must outlive the injection
    depth_sensor.open(depth_profile)
    color_sensor.open(color_profile)
    depth_sensor.start(queue)
    color_sensor.start(queue)
    try:
        for k, f in enumerate(frames):
            if f.intrinsics != K or f.depth_m.shape != (H, W) or f.rgb.shape != (H, W, 3):
                raise ValueError(f"frames[{k}] differs in size or intrinsics from frames[0] ({W}x{H})")
            units = np.round(np.asarray(f.depth_m, dtype=np.float64) / scale)
            units[(units < 0) | (units > 65535) | ~np.isfinite(units)] = 0
            depth_u16 = np.ascontiguousarray(units.astype(np.uint16))
            rgb = np.ascontiguousarray(f.rgb, dtype=np.uint8)
            keep += [depth_u16, rgb]
            for sensor, prof, arr, bpp in ((depth_sensor, depth_profile, depth_u16, 2), (color_sensor, color_profile, rgb, 3)):
                sf = rs.software_video_frame()
                sf.pixels = arr
                sf.bpp = bpp
                sf.stride = W * bpp
                sf.timestamp = float(f.timestamp_s) * 1000.0
                sf.domain = rs.timestamp_domain.hardware_clock
                sf.frame_number = k
                sf.profile = prof.as_video_stream_profile()
                if sensor is depth_sensor:
                    sf.depth_units = float(scale)
                sensor.on_video_frame(sf)
    finally:
        depth_sensor.stop()
        color_sensor.stop()
        depth_sensor.close()
        color_sensor.close()
        recorder.pause()
        del recorder  # the file is finalised when the recorder is destroyed
    return len(frames)
