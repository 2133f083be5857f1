"""The BROAD reader against the real trials (scipy.io.loadmat as the independent truth),
and against damaged or odd files made here."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from esekf.errors import LogError
from esekf.readers import ReadOptions, read_log
from esekf.readers.broad import broad_timestamps, read_broad

BROAD_DIR = Path(
    os.environ.get("ESEKF_BROAD_DIR", Path(__file__).resolve().parents[2] / "shared/data/broad/data_mat")
)
TRIALS = ["01_undisturbed_slow_rotation_A", "36_disturbed_attached_magnet_5cm"]


@pytest.fixture(scope="module")
def broad_dir() -> Path:
    if not BROAD_DIR.is_dir() or not any(BROAD_DIR.glob("*.mat")):
        pytest.skip(f"BROAD data not found at {BROAD_DIR} (set ESEKF_BROAD_DIR)")
    return BROAD_DIR


@pytest.mark.parametrize("trial", TRIALS)
def test_real_trial_matches_loadmat(broad_dir: Path, trial: str) -> None:
    path = broad_dir / f"{trial}.mat"
    ref = scipy.io.loadmat(str(path))
    log = read_log(path)
    n = ref["imu_gyr"].shape[0]
    rate = float(ref["sampling_rate"].item())

    assert rate == pytest.approx(2000 / 7, rel=1e-12)
    assert len(log) == n
    assert np.array_equal(log.gyr_b, ref["imu_gyr"])
    assert np.array_equal(log.acc_b, ref["imu_acc"])
    assert np.array_equal(log.mag_b, ref["imu_mag"])
    assert log.mag_new.all()
    # The one timestamp formula; for 2000/7 Hz it is exactly k * 3.5 ms.
    assert np.array_equal(log.t_ns, np.round(np.arange(n) * (1e9 / rate)).astype(np.int64))
    assert np.array_equal(log.t_ns, np.arange(n, dtype=np.int64) * 3_500_000)
    assert log.rate_hz == pytest.approx(rate, rel=1e-12)

    # Ground truth shares the IMU's stamps; NaN rows stay NaN.
    q = ref["opt_quat"]
    valid = np.all(np.isfinite(q), axis=1)
    assert (~valid).sum() > 0  # these trials do lose the optical body for a while
    assert np.array_equal(log.truth.t_ns, log.t_ns)
    assert np.array_equal(log.truth.valid, valid)
    assert np.all(np.isnan(log.truth.q_rb_wxyz[~valid]))
    np.testing.assert_allclose(log.truth.q_rb_wxyz[valid], q[valid], rtol=0, atol=1e-12)
    np.testing.assert_allclose(log.truth_at_samples()[valid], q[valid], rtol=0, atol=1e-12)

    assert np.array_equal(log.score_mask, ref["movement"].reshape(-1) == 1)
    assert log.name == trial
    assert trial in log.provenance["info"]
    assert "doi:10.3390/data6070072" in log.provenance["citation"]
    assert log.repairs == ()


def test_broad_timestamps_formula() -> None:
    assert broad_timestamps(4, 2000 / 7).tolist() == [0, 3_500_000, 7_000_000, 10_500_000]
    assert broad_timestamps(3, 3.0).tolist() == [0, 333_333_333, 666_666_667]


# -- files made here ------------------------------------------------------------------------

def _trial(n: int = 600, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    gyr = np.column_stack([0.2 * np.sin(k / 40), 0.1 * np.cos(k / 23), 0.05 * np.ones(n)])
    acc = np.array([0.0, 0.0, 9.81]) + rng.normal(scale=0.03, size=(n, 3))
    mag = np.array([15.0, 20.0, -38.0]) + rng.normal(scale=0.2, size=(n, 3))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[:30] = np.nan
    movement = ((k > 100) & (k < 500)).astype(np.uint8).reshape(-1, 1)
    return {"imu_gyr": gyr, "imu_acc": acc, "imu_mag": mag, "opt_quat": q, "opt_pos": np.zeros((n, 3)),
            "movement": movement, "sampling_rate": np.array([[2000 / 7]]), "info": "a synthetic trial"}


def _save(path: Path, data: dict) -> Path:
    scipy.io.savemat(str(path), data)
    return path


def test_synthetic_mat_round_trip(tmp_path: Path) -> None:
    d = _trial()
    log = read_broad(_save(tmp_path / "07_fake.mat", d))
    assert np.array_equal(log.gyr_b, d["imu_gyr"])
    assert np.array_equal(log.truth.valid, np.arange(600) >= 30)
    assert np.array_equal(log.score_mask, d["movement"].ravel() == 1)
    assert log.provenance["info"] == "a synthetic trial"
    assert log.name == "07_fake"


def test_missing_variable_is_named(tmp_path: Path) -> None:
    d = _trial()
    del d["imu_acc"]
    path = _save(tmp_path / "m.mat", d)
    with pytest.raises(LogError, match=r"m\.mat: not a BROAD trial: missing variable\(s\) imu_acc; "
                                       r"present: imu_gyr, imu_mag, info, movement, opt_pos, opt_quat, "
                                       r"sampling_rate"):
        read_broad(path)
    d = _trial()
    del d["sampling_rate"]
    with pytest.raises(LogError, match=r"missing variable\(s\) sampling_rate"):
        read_broad(_save(tmp_path / "r.mat", d))


@pytest.mark.parametrize(("name", "value", "message"), [
    ("imu_gyr", np.zeros((600, 2)), r"imu_gyr must have shape \(N, 3\), got \(600, 2\)"),
    ("imu_acc", np.zeros((599, 3)), r"imu_acc has 599 rows but imu_gyr has 600"),
    ("opt_quat", np.zeros((600, 3)), r"opt_quat must have shape \(N, 4\)"),
    ("movement", np.full((600, 1), 2, np.uint8), r"sample index 0: movement must be 0 or 1"),
    ("sampling_rate", np.array([[0.0]]), r"sampling_rate must be a positive number"),
    ("sampling_rate", np.array([[100.0, 200.0]]), r"sampling_rate must be one number"),
    ("imu_gyr", "text", r"imu_gyr is not a numeric array"),
])
def test_bad_variables(tmp_path: Path, name: str, value: object, message: str) -> None:
    d = _trial()
    d[name] = value
    with pytest.raises(LogError, match=message):
        read_broad(_save(tmp_path / "b.mat", d))


def test_non_finite_imu_rows_refused_or_repaired(tmp_path: Path) -> None:
    d = _trial()
    d["imu_gyr"][123, 1] = np.nan
    d["imu_acc"][400, 2] = np.inf
    path = _save(tmp_path / "nan.mat", d)
    with pytest.raises(LogError, match=r"nan\.mat, sample index 123: gyr_b holds NaN"):
        read_broad(path)
    log = read_log(path, repair=True)
    assert len(log) == 598
    assert log.repairs[0].indices == (123, 400)
    keep = np.delete(np.arange(600), [123, 400])
    assert np.array_equal(log.t_ns, keep * 3_500_000)
    assert np.array_equal(log.score_mask, d["movement"].ravel()[keep] == 1)


def test_non_unit_truth_is_refused(tmp_path: Path) -> None:
    d = _trial()
    d["opt_quat"][200] = [0.0, 0.0, 0.0, 0.0]
    with pytest.raises(LogError, match=r"z\.mat, sample index 200: ground-truth quaternion is not unit"):
        read_broad(_save(tmp_path / "z.mat", d))


@pytest.mark.parametrize("keep", [0.02, 0.5, 0.99])
def test_truncated_mat(tmp_path: Path, keep: float) -> None:
    whole = _save(tmp_path / "whole.mat", _trial()).read_bytes()
    cut = tmp_path / "cut.mat"
    cut.write_bytes(whole[: int(len(whole) * keep)])
    truncated = r"cut\.mat: (cannot read the \.mat file: it ends inside |not a BROAD trial)"
    with pytest.raises(LogError, match=truncated):
        read_log(cut)


def test_garbage_with_mat_suffix(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mat"
    junk.write_bytes(b"this is not a matlab file at all" * 20)
    with pytest.raises(LogError, match=r"junk\.mat: not a Matlab \.mat file: no MAT-file header"):
        read_log(junk)


def test_hdf5_same_names_and_transposed_arrays(tmp_path: Path) -> None:
    h5py = pytest.importorskip("h5py")
    d = _trial()
    path = tmp_path / "07_fake.hdf5"
    with h5py.File(path, "w") as f:
        f["imu_gyr"] = d["imu_gyr"]
        f["imu_acc"] = d["imu_acc"].T  # Matlab-style (3, N)
        f["imu_mag"] = d["imu_mag"]
        f["opt_quat"] = d["opt_quat"].T
        f["movement"] = d["movement"].T
        f.attrs["sampling_rate"] = 2000 / 7
        f["info"] = "a synthetic trial"
    ref = read_broad(_save(tmp_path / "07_fake.mat", d))
    for log in (read_broad(path), read_log(path)):
        assert log.provenance["format"] == "BROAD HDF5"
        assert np.array_equal(log.t_ns, ref.t_ns)
        assert np.array_equal(log.acc_b, ref.acc_b)
        assert np.array_equal(log.truth.q_rb_wxyz, ref.truth.q_rb_wxyz, equal_nan=True)
        assert np.array_equal(log.score_mask, ref.score_mask)
        assert log.provenance["info"] == "a synthetic trial"


def test_truncated_hdf5(tmp_path: Path) -> None:
    h5py = pytest.importorskip("h5py")
    path = tmp_path / "t.hdf5"
    with h5py.File(path, "w") as f:
        f["imu_gyr"] = np.zeros((5000, 3))
    cut = tmp_path / "cut.hdf5"
    cut.write_bytes(path.read_bytes()[:3000])
    with pytest.raises(LogError, match=r"cut\.hdf5: cannot read an HDF5 file: its HDF5 data cannot be read"):
        read_broad(cut, ReadOptions())
