"""Config and parameter files: regular files only, at most 1 MB, UTF-8; each refusal one clear error, and
`gateway` exits 2 with one line for them (no growth on /dev/zero, no block on a FIFO, no traceback)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from gateway.config import load_config
from gateway.params import read_overrides, write_overrides
from gateway.safety.config import ConfigError
from gateway.textfile import MAX_TEXT_FILE_BYTES, read_text_file


def test_a_regular_utf8_file_is_read(tmp_path: Path) -> None:
    p = tmp_path / "ok.yaml"
    p.write_text("safety:\n  ceiling_height_m: 12  # höhe\n", encoding="utf-8")
    assert "höhe" in read_text_file(p)
    assert load_config(p).safety.ceiling_height_m == 12.0


@pytest.mark.parametrize("make, words", [
    (lambda d: Path("/dev/zero"), "is a character device, not a regular file"),
    (lambda d: d, "is a directory, not a regular file"),
    (lambda d: (os.mkfifo(d / "fifo"), d / "fifo")[1], "is a FIFO, not a regular file"),
    (lambda d: (d / "big.yaml", (d / "big.yaml").write_bytes(b"#" * (MAX_TEXT_FILE_BYTES + 1)))[0],
     "larger than 1 MB"),
    (lambda d: (d / "latin1.yaml", (d / "latin1.yaml").write_bytes(b"a: 1\nb: h\xf6he\n"))[0],
     "not UTF-8 text (byte 0xf6 at line 2)"),
])
def test_refusals_name_the_file_and_the_reason(tmp_path: Path, make, words: str) -> None:
    path = make(tmp_path)
    with pytest.raises(ConfigError) as e:
        load_config(path)
    assert e.value.key == str(path) and words in e.value.reason
    with pytest.raises(ConfigError) as e:
        read_overrides(Path(path))
    assert words in e.value.reason


def test_a_missing_parameter_file_is_no_overrides_and_a_device_is_never_replaced(tmp_path: Path) -> None:
    assert read_overrides(tmp_path / "none.yaml") == {}
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(OSError, match="not a regular file"):
        write_overrides(tmp_path / "fifo", load_config(), {"safety.margin_m"})
    assert (tmp_path / "fifo").is_fifo()


@pytest.mark.io
@pytest.mark.parametrize("args, words", [
    (("--config", "/dev/zero"), "/dev/zero: is a character device"),
    (("--param-file", "/dev/null"), "/dev/null: is a character device"),
])
def test_the_gateway_exits_2_with_one_line(tmp_path: Path, args: tuple[str, ...], words: str) -> None:
    r = subprocess.run([sys.executable, "-m", "gateway.cli", "--vehicle", "udpin:127.0.0.1:0", "--gcs",
                        "udpin:127.0.0.1:0", *args], capture_output=True, text=True, timeout=30, cwd=tmp_path)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and words in lines[0], r.stderr
