"""Bad images given to `berth detect`: zero-byte, garbage, cut off, wrong size for the camera.

Made at test time from one frame of the embedded run. Each must exit 1 with one
`berth: error:` line naming the image (and, for a size mismatch, both sizes), and the
--draw folder must not appear.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from tests.badinput.conftest import RUN_DIR, assert_one_error, run_berth


def _resized(width: int, height: int) -> Callable[[Path], bytes]:
    def make(good: Path) -> bytes:
        import cv2

        image = cv2.resize(cv2.imread(str(good)), (width, height))
        ok, data = cv2.imencode(good.suffix, image)
        assert ok
        return bytes(data)
    return make


# (case id, bytes from the good image, needles besides the file name)
CASES: list[tuple[str, Callable[[Path], bytes], tuple[str, ...]]] = [
    ("zero-bytes", lambda good: b"", ('empty', '0 bytes')),
    ("garbage", lambda good: bytes(range(256)) * 64, ('decode', '{size} bytes')),
    ("text", lambda good: b"not an image\n" * 10, ('decode', '{size} bytes')),
    ("cut-in-half", lambda good: good.read_bytes()[: good.stat().st_size // 2],
     ('decode', '{size} bytes')),
    ("header-only", lambda good: good.read_bytes()[:64], ('decode', '{size} bytes')),
    ("bytes-flipped", lambda good: bytes(b ^ 0xFF for b in good.read_bytes()),
     ('decode', '{size} bytes')),
    ("half-size", _resized(640, 360), ('image is 640x360', 'camera 1280x720')),
    ("portrait", _resized(720, 1280), ('image is 720x1280', 'camera 1280x720')),
    ("one-pixel", _resized(1, 1), ('image is 1x1', 'camera 1280x720')),
]


@pytest.mark.parametrize("kind", ["jpeg", "png"])
@pytest.mark.parametrize(("make", "needles"), [pytest.param(m, n, id=c) for c, m, n in CASES])
def test_detect_refuses_a_bad_image(kind: str, make: Callable[[Path], bytes],
                                    needles: tuple[str, ...], frame_jpeg: Path, frame_png: Path,
                                    tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    good = frame_jpeg if kind == "jpeg" else frame_png
    bad = tmp_path / f"bad{good.suffix}"
    bad.write_bytes(make(good))
    out = tmp_path / "drawn"
    code, lines = run_berth(["detect", str(bad), "--camera", str(RUN_DIR / "camera.yaml"),
                             "--draw", str(out), "--json"], capsys)
    # {size}: the bad file's size, the one thing a file that does not decode is.
    needles = tuple(n.format(size=bad.stat().st_size) for n in needles)
    assert_one_error(code, lines, str(bad), *needles)
    assert not out.exists()


def test_detect_reads_the_good_frame(frame_jpeg: Path, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    # The cases above start from this frame: it must be a good one, with tags in view.
    code = run_berth(["detect", str(frame_jpeg), "--camera", str(RUN_DIR / "camera.yaml"),
                      "--json"], capsys)[0]
    assert code == 0
