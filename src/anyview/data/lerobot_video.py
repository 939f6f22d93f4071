"""MP4 video features of a LeRobot v3.0 dataset, written and read with PyAV.

One file holds many episodes one after another (``videos/<key>/chunk-000/file-000.mp4``); an
episode's frames start at its ``from_timestamp`` in that file. LeRobot finds a frame by its
time, ``from_timestamp + timestamp``, and refuses one more than ``tolerance_s`` (1e-4 s) off,
so frames are written with exact presentation times: frame k of the file at k / fps.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from anyview.data.lerobot_format import fail

TOLERANCE_S = 1e-4  # LeRobotDataset's default tolerance_s
VCODECS = ("libsvtav1", "h264")  # LeRobot's default (AV1) and the widest-played one
PIX_FMTS = ("yuv420p", "yuv444p")


@dataclass(frozen=True)
class VideoCodec:
    """How RGB is encoded. The defaults are LeRobot's own (``encode_video_frames``): AV1 from
    SVT-AV1 at preset 12, yuv420p, a key frame every 2 frames (cheap random access), crf 30."""

    vcodec: str = "libsvtav1"
    pix_fmt: str = "yuv420p"
    crf: int = 30
    g: int = 2

    def check(self, height: int, width: int, where: str) -> None:
        if self.vcodec not in VCODECS:
            fail(where, f"--vcodec {self.vcodec}: choose one of {', '.join(VCODECS)}")
        if self.pix_fmt not in PIX_FMTS:
            fail(where, f"--pix-fmt {self.pix_fmt}: choose one of {', '.join(PIX_FMTS)}")
        if self.vcodec == "libsvtav1" and self.pix_fmt != "yuv420p":
            fail(where, "libsvtav1 encodes yuv420p only; use --vcodec h264 for --pix-fmt yuv444p")
        if not 0 <= self.crf <= 51:
            fail(where, f"--crf must lie in 0..51, got {self.crf}")
        if self.pix_fmt == "yuv420p" and (height % 2 or width % 2):
            fail(where, f"images are {width}x{height}: yuv420p needs even sizes; use --vcodec h264 --pix-fmt yuv444p")

    def options(self) -> dict[str, str]:
        opts = {"g": str(self.g), "crf": str(self.crf)}
        if self.vcodec == "libsvtav1":
            opts["preset"] = "12"
        return opts


class VideoWriter:
    """Appends episodes' RGB frames to one MP4; ``frames`` counts them, ``bytes`` what was muxed."""

    def __init__(self, path: Path, height: int, width: int, fps: int, codec: VideoCodec):
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path, self.fps, self.frames, self.bytes = path, fps, 0, 0
        # SVT-AV1 prints its configuration (and, for tiny frames, tuning warnings) to stderr: errors only.
        os.environ.setdefault("SVT_LOG", "1")
        self._out = av.open(str(path), "w")
        self._stream = self._out.add_stream(codec.vcodec, rate=fps, options=codec.options())
        self._stream.width, self._stream.height, self._stream.pix_fmt = width, height, codec.pix_fmt
        self._stream.codec_context.time_base = Fraction(1, fps)

    @property
    def seconds(self) -> float:
        """The time at which the next frame will be shown: where an episode appended now starts."""
        return self.frames / self.fps

    def write(self, frames: np.ndarray) -> None:
        for img in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            frame.pts, frame.time_base = self.frames, Fraction(1, self.fps)
            self._mux(self._stream.encode(frame))
            self.frames += 1

    def close(self) -> None:
        self._mux(self._stream.encode())  # flush the encoder's delayed frames
        self._out.close()

    def _mux(self, packets) -> None:
        for p in packets:
            self.bytes += p.size
            self._out.mux(p)


def video_info(path: Path) -> dict:
    """The ``info`` entry of a video feature in info.json (LeRobot's ``get_video_info``)."""
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        return {
            "video.height": s.height,
            "video.width": s.width,
            "video.codec": s.codec_context.codec.canonical_name,
            "video.pix_fmt": s.codec_context.pix_fmt,
            "video.is_depth_map": False,
            "video.fps": int(s.base_rate),
            "video.channels": 3,
            "has_audio": bool(c.streams.audio),
        }


def read_frames(path: Path, times: np.ndarray, size: tuple[int, int] | None = None) -> np.ndarray:
    """RGB uint8 [n, H, W, 3] of the frames shown at ``times`` (seconds into the file, ascending
    within an episode), each within LeRobot's tolerance of a frame's presentation time."""
    times = np.asarray(times, dtype=np.float64)
    t0, t1 = float(times.min()), float(times.max())
    loaded_t: list[float] = []
    loaded: list[np.ndarray] = []
    try:
        with av.open(str(path)) as c:
            s = c.streams.video[0]
            s.thread_type = "AUTO"
            # Back to the key frame before the episode, then decode forward through it.
            c.seek(max(0, int(t0 / s.time_base) - 1), stream=s, backward=True, any_frame=False)
            for frame in c.decode(s):
                if frame.pts is None:
                    continue
                t = float(frame.pts * s.time_base)
                if t < t0 - TOLERANCE_S:
                    continue
                if t > t1 + TOLERANCE_S:
                    break
                loaded_t.append(t)
                loaded.append(frame.to_ndarray(format="rgb24"))
    except (av.error.FFmpegError, IndexError) as e:  # IndexError: a file without a video stream
        fail(path, f"cannot be decoded as a video ({type(e).__name__}: {e})")
    if not loaded:
        fail(path, f"holds no frame between {t0:.3f} s and {t1:.3f} s (the video is shorter than the episodes say)")
    lt = np.asarray(loaded_t)
    i = np.searchsorted(lt, times)  # the nearest loaded frame: the one before or after
    lo, hi = np.clip(i - 1, 0, len(lt) - 1), np.clip(i, 0, len(lt) - 1)
    idx = np.where(np.abs(lt[lo] - times) <= np.abs(lt[hi] - times), lo, hi)
    off = np.abs(lt[idx] - times)
    bad = np.flatnonzero(off >= TOLERANCE_S)
    if len(bad):
        t = times[bad[0]]
        fail(path, f"has no frame at {t:.4f} s (nearest {lt[idx[bad[0]]]:.4f} s; {len(bad)} of {len(times)} frames missing): "
             "the video is shorter than the episodes say, or its timestamps are off")  # fmt: skip
    out = np.stack([loaded[i] for i in idx])
    if size is not None and out.shape[1:3] != size:
        fail(path, f"frames are {out.shape[2]}x{out.shape[1]}, info.json says {size[1]}x{size[0]}")
    return out
