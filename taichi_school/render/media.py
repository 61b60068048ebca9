"""Picture files: PNG written atomically, MP4 movies encoded by ffmpeg on a background thread."""
from __future__ import annotations

import atexit
import os
import queue
import sys
import threading
from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..files import check_own_file, claim_own_file
# The picture names are the run folder's; rerender and figure take them from here.
from ..runfolder import picture_names, time_text  # noqa: F401

# --------------------------------------------------------------------------- files

def write_png_atomic(path, image: np.ndarray, compress_level: int = 3) -> Path:
    """Write ``image`` as a PNG at ``path`` atomically.

    The PNG goes to a temporary file in the same folder, is flushed and
    fsync'ed, then replaces ``path`` (``os.replace``, then the folder is
    fsync'ed), so a reader sees the old picture or the new one, never half of
    one (:func:`taichi_school.files.atomic_write`).

    Parameters
    ----------
    path : str or os.PathLike
        The PNG file.
    image : numpy.ndarray of uint8, shape (H, W, 3) or (H, W, 4)
        RGB or RGBA pixels.
    compress_level : int, optional
        zlib's 0..9: 1 is several times faster than 6 and the files are only somewhat
        larger (good for ``latest.png``, rewritten every frame).

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    from PIL import Image

    from ..files import atomic_write
    path = Path(path)
    img = Image.fromarray(np.ascontiguousarray(np.asarray(image, dtype=np.uint8)))
    with atomic_write(path, "wb") as fh:
        img.save(fh, format="PNG", compress_level=int(compress_level))
    return path


def next_movie_path(path) -> Path:
    """A movie file name that no entry has yet.

    A symbolic link, even one to nothing, takes its name (it is never written through).

    Parameters
    ----------
    path : str or os.PathLike
        The wanted name.

    Returns
    -------
    pathlib.Path
        ``path`` if no entry has its name, else the first free ``stem.partK.suffix``
        (K = 2, 3, ...).
    """
    path = Path(path)
    if not os.path.lexists(path):
        return path
    k = 2
    while True:
        cand = path.with_name(f"{path.stem}.part{k}{path.suffix}")
        if not os.path.lexists(cand):
            return cand
        k += 1


def _round_even(n: int) -> int:
    """``n`` rounded up to an even number of pixels (at least 2)."""
    return max(2, (int(n) + 1) // 2 * 2)


def check_movie_size(size, what: str = "movie size") -> tuple[int, int]:
    """The size of a movie, checked even: H.264 in yuv420p stores colour at half
    resolution, so it cannot encode an odd width or height.

    Parameters
    ----------
    size : tuple of int (width, height)
        [pixels].
    what : str, optional
        What the size is, in the error message.

    Returns
    -------
    tuple of int (width, height)
        [pixels].

    Raises
    ------
    UsageError
        When the width or height is odd.
    """
    w, h = (int(x) for x in size)
    if w % 2 or h % 2:
        raise UsageError(f"{what} {w}x{h}: a movie needs an even width and height (H.264, yuv420p); "
                         f"give e.g. {w - w % 2}x{h - h % 2}")
    return w, h


class MovieWriter:
    """H.264 (yuv420p) MP4 writer fed from a bounded queue by a background thread.

    ``append(frame)`` copies the frame into the queue and returns at once
    unless ``queue_size`` frames are already waiting (then it blocks, so
    memory stays bounded); a writer thread hands the frames to imageio's
    ffmpeg plugin. Frames of another size than the movie's are cropped or padded
    (edge pixels repeated) to it. ``close()`` always finalises the file (also on
    errors, at exit, and when used as a context manager); an error of the
    writer thread is raised from the next ``append``/``close``.

    Sharing the CPU with a simulation: ffmpeg runs with few encoder threads and a
    fast x264 preset, and the writer thread and its ffmpeg process run ``nice``
    steps below the caller's priority (Linux, where niceness is per thread), so the
    encoder uses the gaps between the simulation's parallel loops instead of
    stretching them.

    Parameters
    ----------
    path : str or os.PathLike
        The MP4 file. Any path works, e.g. ``movie.part2.mp4`` for the second part of a
        resumed run (see :func:`next_movie_path`).
    fps : float, optional
        Frames per second of the movie.
    quality : float or None, optional
        imageio's 1..10 (10 best); None leaves ffmpeg's own choice.
    size : tuple of int (width, height) or None, optional
        The movie's size [pixels], both even (see :func:`check_movie_size`). None: the
        first frame fixes it, padded by one edge row or column where it is odd (no
        padding to macro-blocks: ffmpeg is told ``macro_block_size`` 2).
    queue_size : int, optional
        Frames that may wait in the queue.
    codec : str, optional
        ffmpeg's encoder.
    preset : str or None, optional
        x264 ``preset`` (for a codec with "264" in its name); None leaves ffmpeg's choice.
    threads : int or None, optional
        ffmpeg's encoder threads; None leaves ffmpeg's choice.
    nice : int or None, optional
        Niceness steps below the caller's priority; None or 0 leaves it.

    Raises
    ------
    UsageError
        When ``quality`` is outside 1..10 or ``size`` is odd.
    LinkedFileError
        When ``path`` is a symbolic link, a hard link or not a regular file (it is
        never written through).
    """

    def __init__(self, path, fps: float = 30.0, quality: float | None = 7.0,
                 size: tuple[int, int] | None = None, queue_size: int = 8,
                 codec: str = "libx264", preset: str | None = "veryfast",
                 threads: int | None = 1, nice: int | None = 10):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        check_own_file(self.path, hard=True)  # ffmpeg opens by name and writes in place
        self.fps = float(fps)
        if quality is not None and not 1 <= float(quality) <= 10:
            raise UsageError(f"movie quality {quality} must be in 1..10")
        self.quality = None if quality is None else float(quality)
        self.codec = codec
        self.preset = preset
        self.threads = threads
        self.nice = nice
        self.size = None if size is None else check_movie_size(size)
        self.frames = 0  # frames accepted
        self.written = 0  # frames handed to ffmpeg
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, int(queue_size)))
        self._error: BaseException | None = None
        self._closed = False
        self._abort = False
        self._lock = threading.Lock()
        self._writer = None
        self._thread = threading.Thread(target=self._run, name=f"movie:{self.path.name}", daemon=True)
        self._thread.start()
        atexit.register(self.close)

    def _open(self):
        import imageio.v2 as imageio
        claim_own_file(self.path)  # ffmpeg then writes the plain file made here, not a link
        kwargs = dict(format="FFMPEG", mode="I", fps=self.fps, codec=self.codec,
                      pixelformat="yuv420p", macro_block_size=2, ffmpeg_log_level="error")
        if self.quality is not None:
            kwargs["quality"] = self.quality
        params = []
        if self.preset and "264" in self.codec:
            params += ["-preset", str(self.preset)]
        if self.threads:
            params += ["-threads", str(int(self.threads))]
        if params:
            kwargs["output_params"] = params
        return imageio.get_writer(str(self.path), **kwargs)

    def _lower_priority(self):
        """Nice this thread (and so the ffmpeg it starts) on Linux; elsewhere do nothing."""
        if not self.nice or not sys.platform.startswith("linux"):
            return
        try:
            tid = threading.get_native_id()
            os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid)
                                                     + int(self.nice)))
        except (AttributeError, OSError):
            pass

    def _run(self):
        self._lower_priority()
        while True:
            frame = self._queue.get()
            if frame is None:
                return
            if self._error is not None or self._abort:
                continue  # drain
            try:
                if self._writer is None:
                    self._writer = self._open()
                self._writer.append_data(frame)
                self.written += 1
            except BaseException as exc:  # noqa: BLE001 - reported to the caller
                self._error = exc

    def _fit(self, frame: np.ndarray) -> np.ndarray:
        frame = np.asarray(frame)
        if frame.dtype != np.uint8:
            raise ValueError(f"movie frames must be uint8, not {frame.dtype}")
        if frame.ndim == 2:
            frame = np.repeat(frame[..., None], 3, axis=2)
        frame = frame[..., :3]
        if self.size is None:
            self.size = (_round_even(frame.shape[1]), _round_even(frame.shape[0]))
        w, h = self.size
        frame = frame[:h, :w]
        ph, pw = h - frame.shape[0], w - frame.shape[1]
        if ph or pw:
            frame = np.pad(frame, ((0, ph), (0, pw), (0, 0)), mode="edge")
        return np.array(frame, dtype=np.uint8, order="C", copy=True)

    def append(self, frame: np.ndarray) -> None:
        """Queue one frame (blocks only while the queue is full).

        Parameters
        ----------
        frame : numpy.ndarray of uint8, shape (H, W, 3), (H, W, 4) or (H, W)
            RGB pixels (an alpha channel is dropped, grey is repeated).

        Raises
        ------
        RuntimeError
            When the movie is closed or the writer thread failed.
        """
        if self._closed:
            raise RuntimeError(f"movie {self.path} is closed")
        if self._error is not None:
            raise RuntimeError(f"writing movie {self.path} failed: {self._error}") from self._error
        self._queue.put(self._fit(frame))
        self.frames += 1

    write = append

    def close(self) -> None:
        """Finish the queued frames and finalise the MP4 (idempotent).

        Raises
        ------
        RuntimeError
            When writing the movie failed.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
        try:
            atexit.unregister(self.close)
        except Exception:  # noqa: BLE001
            pass
        try:
            try:
                self._queue.put(None)
                self._thread.join()
            except BaseException:
                # interrupted (Ctrl-C): drop the frames still queued, but let
                # the thread finish the one it is encoding before finalising
                self._abort = True
                self._thread.join()
                raise
        finally:
            if self._writer is not None:
                try:
                    self._writer.close()
                except BaseException as exc:  # noqa: BLE001
                    if self._error is None:
                        self._error = exc
        if self._error is not None:
            raise RuntimeError(f"writing movie {self.path} failed: {self._error}") from self._error

    def __enter__(self) -> "MovieWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
            return
        try:  # finalise the file, but let the original exception propagate
            self.close()
        except Exception as err:  # noqa: BLE001
            import warnings
            warnings.warn(f"closing movie {self.path}: {err}", RuntimeWarning, stacklevel=2)


#: zlib level of snapshots (written once, so smaller files are worth the time).
SNAPSHOT_COMPRESS_LEVEL = 6
