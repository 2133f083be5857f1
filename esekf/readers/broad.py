"""Reader for trials of the BROAD benchmark (Matlab .mat, or HDF5 where h5py is installed).

A trial holds ``imu_gyr`` (N, 3) rad/s, ``imu_acc`` (N, 3) m/s^2, ``imu_mag`` (N, 3) uT,
``opt_quat`` (N, 4) ground truth (wxyz, Hamilton, sensor-to-reference, NaN rows where the
optical system lost the body), ``movement`` (N, 1) 0/1, ``sampling_rate`` (Hz, 2000/7) and
``info`` (text). There are no timestamps: sample k is at ``round(k * 1e9 / rate)`` ns, and
the ground truth shares them, so that row k is scored against ground-truth row k exactly as
the benchmark does (the IMU trails the optical data by about 1.2 samples; the benchmark does
not correct it and neither do we).

The upstream repository says its ``data_hdf5`` and ``data_mat`` files hold identical data;
its HDF5 layout is not documented, so the HDF5 reader looks for the same names as datasets
(or, for ``sampling_rate`` and ``info``, attributes) at the file's root, and accepts arrays
stored transposed (as Matlab's own v7.3 files, which are HDF5, store them).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from esekf.errors import LogError
from esekf.log import GroundTruth, ImuLog, make_log
from esekf.readers import ReadOptions

__all__ = ["BROAD_CITATION", "broad_timestamps", "read_broad"]

BROAD_CITATION = (
    "D. Laidig, M. Caruso, A. Cereatti, T. Seel, \"BROAD - A Benchmark for Robust Inertial "
    "Orientation Estimation\", Data 6(7):72, 2021, doi:10.3390/data6070072 (CC-BY-4.0)"
)

HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
REQUIRED = ("imu_gyr", "imu_acc", "sampling_rate")
OPTIONAL = ("imu_mag", "opt_quat", "movement", "info")


def broad_timestamps(n: int, rate_hz: float) -> np.ndarray:
    """Sample times in int64 ns for a trial of ``n`` samples at ``rate_hz``.

    The one formula every part of the project uses for BROAD (the sample converter too),
    so that the same trial gets the same stamps whichever way it is read.
    """
    return np.round(np.arange(n) * (1e9 / rate_hz)).astype(np.int64)


def read_broad(path: str | Path, options: ReadOptions | None = None) -> ImuLog:
    """Read one BROAD trial (.mat or .hdf5) into a validated :class:`ImuLog`."""
    path = Path(path)
    options = options or ReadOptions()
    src = str(path)
    if not path.is_file():
        raise LogError("no such file", path=src)
    with path.open("rb") as f:
        head = f.read(8)
    if not head:
        raise LogError("file is empty", path=src)
    if head.startswith(HDF5_MAGIC) or path.suffix.lower() in (".hdf5", ".h5"):
        data, fmt = _load_hdf5(path), "BROAD HDF5"
    else:
        data, fmt = _load_mat(path), "BROAD .mat"

    missing = [k for k in REQUIRED if k not in data]
    if missing:
        present = sorted(data) or ["none"]
        raise LogError(
            f"not a BROAD trial: missing variable(s) {', '.join(missing)}; present: {', '.join(present)}",
            path=src,
        )
    rate = _rate(data["sampling_rate"], src)
    gyr = _matrix(data, "imu_gyr", 3, src)
    n = gyr.shape[0]
    acc = _matrix(data, "imu_acc", 3, src, n)
    mag = _matrix(data, "imu_mag", 3, src, n) if "imu_mag" in data else None
    t_ns = broad_timestamps(n, rate)

    truth = None
    if "opt_quat" in data:
        q = _matrix(data, "opt_quat", 4, src, n)
        # Infinite entries are not "unknown" (NaN is); refuse them rather than guess.
        if np.isinf(q).any():
            k = int(np.argmax(np.isinf(q).any(axis=1)))
            raise LogError("opt_quat holds inf (NaN marks unknown ground truth)", path=src, index=k)
        try:
            truth = GroundTruth(t_ns, q, frame_id="broad_reference")
        except LogError as e:
            raise e.located(path=src) from None

    score_mask = None
    if "movement" in data:
        score_mask = _movement(data["movement"], n, src)

    info = _text(data.get("info"))
    provenance = {
        "format": fmt,
        "trial": path.stem,
        "sampling_rate_hz": repr(rate),
        "citation": BROAD_CITATION,
        "license": "CC-BY-4.0",
    }
    if info:
        provenance["info"] = info
    return make_log(
        t_ns, gyr, acc, mag,
        mag_new=None if mag is None else np.ones(n, bool),
        repair=options.repair,
        policy=options.policy,
        truth=truth,
        score_mask=score_mask,
        frame_id="imu",
        name=path.stem,
        source=src,
        provenance=provenance,
    )


# -- loading ----------------------------------------------------------------------------

def _load_mat(path: Path) -> dict[str, object]:
    import scipy.io

    src = str(path)
    with path.open("rb") as f:
        head = f.read(128)
    if len(head) == 128 and head[124:126] == b"\x00\x02"[::-1 if head[126:128] == b"IM" else 1]:
        pass
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # scipy warns about odd headers; the checks below speak
            raw = scipy.io.loadmat(src)
    except NotImplementedError:
        # Matlab v7.3 files are HDF5 behind a 512-byte header; h5py reads them.
        return _load_hdf5(path)
    except Exception as e:  # scipy raises many types on corrupt input (OSError, ValueError, ...)
        raise LogError(_mat_problem(path, head, e), path=src) from None
    return {k: v for k, v in raw.items() if not k.startswith("__")}


def _mat_problem(path: Path, head: bytes, e: Exception) -> str:
    """What is wrong with a .mat file scipy cannot read, in words about the file."""
    size = path.stat().st_size
    version, mark = head[124:126], head[126:128]
    if len(head) < 128 and head.startswith(b"MATLAB"):
        return f"cannot read the .mat file: it ends inside its 128-byte header, after {size} bytes"
    if len(head) < 128 or mark not in (b"IM", b"MI") or version not in (b"\x00\x01", b"\x01\x00"):
        if not head.startswith(b"MATLAB"):
            return f"not a Matlab .mat file: no MAT-file header (the file starts with {head[:8]!r})"
        return "cannot read the .mat file: its 128-byte header is damaged (version or byte-order mark)"
    if isinstance(e, OSError):
        return f"cannot read the .mat file: it ends inside a variable, after {size} bytes (truncated)"
    return "cannot read the .mat file: a variable's record is damaged (the file is corrupt)"


def _load_hdf5(path: Path) -> dict[str, object]:
    try:
        import h5py
    except ImportError:
        raise LogError(
            "reading BROAD HDF5 files needs h5py, which is not installed",
            path=str(path), hint="pip install h5py, or use the trial's .mat file",
        ) from None
    out: dict[str, object] = {}
    try:
        with h5py.File(path, "r") as f:
            for k, v in f.attrs.items():
                out[k] = np.asarray(v)
            for k, v in f.items():
                if isinstance(v, h5py.Dataset):
                    out[k] = _transposed(np.asarray(v[()]))
    except Exception:  # h5py raises OSError, KeyError, RuntimeError... on damaged files
        with path.open("rb") as f:
            head = f.read(520)
        what = "a Matlab v7.3 .mat file" if head.startswith(b"MATLAB") else "an HDF5 file"
        found = head.startswith(HDF5_MAGIC) or head[512:520] == HDF5_MAGIC
        problem = "its HDF5 data cannot be read" if found else "it holds no HDF5 data where HDF5 data belongs"
        raise LogError(
            f"cannot read {what}: {problem}", path=str(path), hint="the file is truncated or corrupt"
        ) from None
    return out


def _transposed(a: np.ndarray) -> np.ndarray:
    if a.ndim == 2 and a.shape[0] in (1, 3, 4) and a.shape[1] > 4:
        return a.T
    return a


# -- checks -----------------------------------------------------------------------------

def _matrix(data: dict, name: str, cols: int, src: str, n: int | None = None) -> np.ndarray:
    a = np.asarray(data[name])
    if a.dtype.kind not in "fiub":
        raise LogError(f"{name} is not a numeric array (dtype {a.dtype})", path=src)
    if a.ndim != 2 or a.shape[1] != cols:
        raise LogError(f"{name} must have shape (N, {cols}), got {a.shape}", path=src)
    if n is not None and a.shape[0] != n:
        raise LogError(f"{name} has {a.shape[0]} rows but imu_gyr has {n}", path=src)
    return np.ascontiguousarray(a, dtype=np.float64)


def _rate(value: object, src: str) -> float:
    a = np.asarray(value)
    if a.size != 1 or a.dtype.kind not in "fiu":
        raise LogError(f"sampling_rate must be one number, got {a.dtype} {a.shape}", path=src)
    rate = float(a.reshape(-1)[0])
    if not np.isfinite(rate) or rate <= 0:
        raise LogError(f"sampling_rate must be a positive number of Hz, got {rate}", path=src)
    return rate


def _movement(value: object, n: int, src: str) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype.kind not in "fiub" or a.size != n or (a.ndim == 2 and 1 not in a.shape) or a.ndim > 2:
        raise LogError(f"movement must be {n} values of 0 or 1, got {a.dtype} {a.shape}", path=src)
    a = a.reshape(-1)
    bad = ~np.isin(a, (0, 1))
    if bad.any():
        k = int(np.argmax(bad))
        raise LogError(f"movement must be 0 or 1, found {a[k]!r}", path=src, index=k)
    return a == 1


def _text(value: object) -> str:
    if value is None:
        return ""
    a = np.asarray(value)
    if a.dtype.kind in "SO" and a.size >= 1:
        item = a.reshape(-1)[0]
        return item.decode("utf-8", "replace") if isinstance(item, bytes) else str(item)
    if a.dtype.kind == "U":
        return "".join(a.reshape(-1).tolist())
    return ""
