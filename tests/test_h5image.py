"""dwl_cli.io.formats.h5image: a file built with the low-level API reads back as h5py's high-level API writes it."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from dwl_cli.io.formats.h5image import COMPACT_BYTES, H5Image

RNG = np.random.default_rng(0)
DATASETS = {
    "f8": RNG.normal(size=(16, 5)),
    "f8 large": RNG.normal(size=(COMPACT_BYTES // 8 + 1,)),  # stored contiguous
    "i8": np.arange(7, dtype=np.int64),
    "bool": np.array([False, True, False]),
    "bytes": np.array([b"demo_0", b"demo_12"], dtype="S"),
    "empty bytes": np.array([], dtype="S"),
    "empty f8": np.zeros((0, 2)),
}
ATTRS = {"n": 5, "neg": -1, "x": 0.25, "name": "T", "json": '{"a": [1, 2]}', "empty": ""}


def read_all(path: Path) -> dict:
    """Every object h5py reads: path -> groups' attributes (value, type) and members, datasets' dtype, shape, values."""
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, o):
            attrs = {k: (v, type(v), getattr(v, "dtype", None)) for k, v in o.attrs.items()}
            if isinstance(o, h5py.Group):
                out[name] = ("group", attrs, list(o))
            else:
                out[name] = ("dataset", o.dtype, o.shape, o[()].tolist(), attrs, h5py.check_string_dtype(o.dtype))
        visit("/", f)
        f.visititems(visit)
    return out


def test_reads_back_as_the_high_level_api_writes_it(tmp_path: Path):
    with h5py.File(tmp_path / "ref.h5", "w") as f:
        g = f.create_group("data/demo_0")
        g.attrs.update(ATTRS)
        for name, a in DATASETS.items():
            g.create_dataset(name, data=a)
        f["data"].create_dataset("text", data=np.array(["running", "success"], dtype=h5py.string_dtype()))
    with H5Image() as img:
        data = img.group(img.root, "data")
        g = img.group(data, "demo_0")
        img.attrs(g, **ATTRS)
        for name, a in DATASETS.items():
            img.dataset(g, name, a)
        img.dataset(data, "text", np.array(["running", "success"], dtype=object), strings=True)
        img.write(tmp_path / "img.h5")
    assert read_all(tmp_path / "img.h5") == read_all(tmp_path / "ref.h5")


def test_the_same_content_gives_the_same_bytes(tmp_path: Path):
    """No time stamps: exporting the same store twice gives the same file."""
    for name in ("a.h5", "b.h5"):
        with H5Image(track_order=True) as img:
            for i in range(3):
                img.attrs(img.group(img.root, f"episode_{i}"), id=i)
            img.write(tmp_path / name)
    assert (tmp_path / "a.h5").read_bytes() == (tmp_path / "b.h5").read_bytes()
    with h5py.File(tmp_path / "a.h5", "r") as f:
        assert list(f) == ["episode_0", "episode_1", "episode_2"]


def test_a_block_that_fails_writes_nothing(tmp_path: Path):
    with pytest.raises(ZeroDivisionError), H5Image() as img:
        img.group(img.root, "data")
        1 / 0
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(FileExistsError):  # a new file only (O_EXCL)
        (tmp_path / "x.h5").write_text("keep")
        H5Image().write(tmp_path / "x.h5")
    assert (tmp_path / "x.h5").read_text() == "keep"
