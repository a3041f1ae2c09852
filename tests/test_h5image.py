"""dwl_cli.io.formats.h5image: a file built with the low-level API reads back as h5py's high-level API writes it."""

from __future__ import annotations

from pathlib import Path

import ctypes

import h5py
import numpy as np
import pytest

from dwl_cli.io.formats import h5image
from dwl_cli.io.formats.h5image import COMPACT_BYTES, H5Image
from h5py import h5d, h5p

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


TEXTS = {"text": np.array(["running", "success"], dtype=object), "same text": np.array(["running", "success"], dtype=object),
         "one": np.array(["épisode"], dtype=object), "grid": np.array([["a", "b"], ["c", ""]], dtype=object),
         "no text": np.array([], dtype=object)}


@pytest.fixture(params=["libhdf5", "h5py"])
def path(request, monkeypatch):
    """Each way H5Image reaches libhdf5: directly (where the library is found) and through h5py's low-level API."""
    if request.param == "h5py":
        monkeypatch.setattr(h5image, "library", lambda: None)
    else:
        assert h5image.library() is not None  # found here: the direct calls are what the exports use
    return request.param


def test_reads_back_as_the_high_level_api_writes_it(tmp_path: Path, path: str):
    with h5py.File(tmp_path / "ref.h5", "w") as f:
        g = f.create_group("data/demo_0")
        g.attrs.update(ATTRS)
        for name, a in DATASETS.items():
            g.create_dataset(name, data=a)
        for name, a in TEXTS.items():
            f["data"].create_dataset(name, data=a.astype(h5py.string_dtype()))
    with H5Image() as img:
        data = img.group(img.root, "data")
        g = img.group(data, "demo_0")
        img.attrs(g, **ATTRS)
        img.datasets(g, DATASETS)
        img.datasets(data, TEXTS)
        img.end(g)
        img.end(data)
        img.write(tmp_path / "img.h5")
    assert read_all(tmp_path / "img.h5") == read_all(tmp_path / "ref.h5")
    with h5py.File(tmp_path / "img.h5", "r") as f:  # small datasets inside their object header, larger ones apart
        layouts = {name: f["data/demo_0"][name].id.get_create_plist().get_layout() for name in DATASETS}
    assert layouts == {"f8": h5d.COMPACT, "f8 large": h5d.CONTIGUOUS, "i8": h5d.COMPACT, "bool": h5d.COMPACT,
                       "bytes": h5d.COMPACT, "empty bytes": h5d.CONTIGUOUS, "empty f8": h5d.CONTIGUOUS}


def test_text_with_a_nul_is_refused_as_h5py_refuses_it(path: str):
    with H5Image() as img:
        for write in (lambda: img.attrs(img.root, name="a\0b"),
                      lambda: img.datasets(img.root, {"t": np.array(["ok", "a\0b"], dtype=object)})):
            with pytest.raises(ValueError, match="VLEN strings do not support embedded NULLs"):
                write()


def test_the_direct_calls_reach_the_library_h5py_uses():
    """The functions are h5py's libhdf5's (an id h5py made is valid there, one it did not is not), and the image
    evicts objects from HDF5's metadata cache as they are closed."""
    lib = h5image.library()
    assert lib is not None
    fapl = h5p.create(h5p.FILE_ACCESS)
    assert lib.Iis_valid(fapl.id) > 0 and lib.Iis_valid(fapl.id + 10**6) <= 0
    get = ctypes.PyDLL(h5py.h5.__file__).H5Pget_evict_on_close
    get.argtypes, get.restype = (ctypes.c_int64, ctypes.POINTER(ctypes.c_bool)), ctypes.c_int
    evict = ctypes.c_bool(False)
    assert get(h5image.file_access().id, ctypes.byref(evict)) >= 0 and evict.value


def test_a_failed_hdf5_call_is_an_oserror_naming_the_object(tmp_path: Path):
    with H5Image() as img:
        g = img.group(img.root, "data")
        img.datasets(g, {"x": np.zeros(3)})
        img.attrs(g, n=1)
        for fail, name in ((lambda: img.group(img.root, "data"), "data"),
                           (lambda: img.datasets(g, {"x": np.ones(2)}), "x"),
                           (lambda: img.attrs(g, n=2), "n")):
            with pytest.raises(OSError, match=f"HDF5 could not create the .* '{name}' in the file being built in memory"):
                fail()
        img.write(tmp_path / "img.h5")
    with h5py.File(tmp_path / "img.h5", "r") as f:  # what was made stays as it was
        assert f["data/x"][()].tolist() == [0, 0, 0] and f["data"].attrs["n"] == 1


def test_the_same_content_gives_the_same_bytes(tmp_path: Path, path: str):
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


def test_datasets_keep_no_room_for_attributes_yet_take_them(tmp_path: Path, monkeypatch):
    """Where libhdf5 is reached directly, datasets get minimized object headers (no room kept for attributes,
    which the exports never give them): a smaller file, to which h5py can still add attributes."""
    sizes = {}
    for way in ("libhdf5", "h5py"):
        if way == "h5py":
            monkeypatch.setattr(h5image, "library", lambda: None)
        with H5Image() as img:
            img.datasets(img.root, {f"d{i}": np.arange(i + 1.0) for i in range(200)})
            img.write(tmp_path / f"{way}.h5")
        sizes[way] = (tmp_path / f"{way}.h5").stat().st_size
    assert sizes["h5py"] - sizes["libhdf5"] > 200 * 100  # over 100 bytes a dataset
    with h5py.File(tmp_path / "libhdf5.h5", "r+") as f:
        f["d7"].attrs.update(note="added later", n=3)
    with h5py.File(tmp_path / "libhdf5.h5", "r") as f:
        assert dict(f["d7"].attrs) == {"note": "added later", "n": 3} and f["d7"][()].tolist() == list(range(8))
