"""The one H.264 writer of the generated videos: the same frames give the same bytes."""

from __future__ import annotations

from pathlib import Path


def h264_writer(path: str | Path, size_wh: tuple[int, int], fps: float, *, threads: int = 2):
    """An imageio-ffmpeg writer (already primed: ``send`` RGB uint8 frames, then ``close``).

    CRF 12 (near lossless, so the reconstruction sees the rendering, not the codec), and
    x264 bit-exact without metadata: identical bytes run to run (FIELD_NOTES).
    """
    import imageio_ffmpeg

    writer = imageio_ffmpeg.write_frames(
        str(path), tuple(size_wh), fps=fps, codec="libx264", quality=None, macro_block_size=2,
        ffmpeg_log_level="error",
        output_params=["-crf", "12", "-preset", "medium", "-threads", str(threads),
                       "-fflags", "+bitexact", "-flags:v", "+bitexact", "-map_metadata", "-1"])
    writer.send(None)
    return writer
