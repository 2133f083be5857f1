"""CSV in and out: the plain layout, the EuRoC/ASL layout, and the estimates writer.

Files are written here with plain Python string formatting (not with the code under test)
and read back; values must come back bit for bit.
"""

from __future__ import annotations

import csv
from decimal import ROUND_HALF_EVEN, Decimal
from pathlib import Path

import numpy as np
import pytest

from esekf.errors import LogError
from esekf.readers import ReadOptions, read_log
from esekf.readers.csv_logs import read_csv, read_euroc, seconds_text_to_ns
from esekf.writers.csv_writer import config_sidecar_path, read_estimates_csv, write_estimates_csv

T0 = 1_403_636_580_838_555_648  # an EuRoC-like epoch stamp: float64 seconds cannot hold it


def _imu(n: int = 400, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = T0 + np.arange(n, dtype=np.int64) * 5_000_000 + rng.integers(-1000, 1000, n)
    k = np.arange(n)
    gyr = np.column_stack([0.3 * np.sin(k / 30), 0.2 * np.cos(k / 17), 0.1 * np.sin(k / 50)])
    gyr += rng.normal(scale=1e-3, size=(n, 3))
    acc = np.array([0.0, 0.0, 9.81]) + rng.normal(scale=0.05, size=(n, 3))
    mag = np.array([20.0, 5.0, -40.0]) + rng.normal(scale=0.3, size=(n, 3))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return {"t": t, "gyr": gyr, "acc": acc, "mag": mag, "q": q}


def _cells(values) -> list[str]:
    return [repr(float(v)) for v in values]


def _write(path: Path, header: list[str], rows: list[list[str]], newline: str = "\n") -> Path:
    path.write_text(newline.join([",".join(header), *[",".join(r) for r in rows]]) + newline)
    return path


# -- plain layout ---------------------------------------------------------------------------

def test_plain_layout_round_trip_is_exact(tmp_path: Path) -> None:
    d = _imu()
    n = d["t"].size
    mag_rows = np.arange(n) % 4 == 1  # magnetometer at a quarter of the rate, none at row 0
    q_known = np.arange(n) % 7 != 0
    movement = (np.arange(n) // 50) % 2
    rows = []
    for i in range(n):
        rows.append([
            str(d["t"][i]), *_cells(d["gyr"][i]), *_cells(d["acc"][i]),
            *(_cells(d["mag"][i]) if mag_rows[i] else ["", "", ""]),
            *(_cells(d["q"][i]) if q_known[i] else ["", "", "", ""]),
            str(movement[i]), "ignored",
        ])
    header = ["t_ns", "gx", "gy", "gz", "ax", "ay", "az", "mx", "my", "mz", "qw", "qx", "qy", "qz",
              "movement", "comment"]
    log = read_csv(_write(tmp_path / "plain.csv", header, rows))

    assert np.array_equal(log.t_ns, d["t"])
    assert np.array_equal(log.gyr_b, d["gyr"])
    assert np.array_equal(log.acc_b, d["acc"])
    # Independent forward fill: each row holds the latest sample at or before it.
    expect = np.empty((n, 3))
    last = None
    first = int(np.argmax(mag_rows))
    for i in range(n):
        if mag_rows[i]:
            last = d["mag"][i]
        expect[i] = last if last is not None else d["mag"][first]
    assert np.array_equal(log.mag_b, expect)
    assert np.array_equal(log.mag_new, mag_rows)
    assert log.truth is not None
    assert np.array_equal(log.truth.t_ns, d["t"])
    assert np.array_equal(log.truth.valid, q_known)
    np.testing.assert_allclose(log.truth.q_rb_wxyz[q_known], d["q"][q_known], rtol=0, atol=1e-15)
    assert np.array_equal(log.score_mask, movement == 1)
    assert log.name == "plain"
    # Row k scores against ground-truth row k, as for BROAD.
    np.testing.assert_allclose(log.truth_at_samples()[q_known], d["q"][q_known], rtol=0, atol=1e-15)


def test_floats_parse_as_python_does(tmp_path: Path) -> None:
    n = 300
    rng = np.random.default_rng(3)
    g = rng.normal(scale=0.2, size=(n, 3)) * 10.0 ** rng.integers(-12, 0, (n, 3))
    a = np.array([0.1, -0.2, 9.81]) + rng.normal(scale=0.01, size=(n, 3))
    rows = [[str(1000 + 5_000_000 * i), *(f"{v:.17g}" for v in g[i]), *(f"{v:.6e}" for v in a[i])]
            for i in range(n)]
    log = read_csv(_write(tmp_path / "f.csv", ["t_ns", "gx", "gy", "gz", "ax", "ay", "az"], rows))
    assert log.gyr_b.tolist() == [[float(f"{v:.17g}") for v in r] for r in g]
    assert log.acc_b.tolist() == [[float(f"{v:.6e}") for v in r] for r in a]


def _exact_ns(text: str) -> int:
    return int((Decimal(text) * 10**9).to_integral_value(rounding=ROUND_HALF_EVEN))


def test_seconds_column_converts_exactly(tmp_path: Path) -> None:
    d = _imu(200)
    texts = [f"{t // 10**9}.{t % 10**9:09d}" for t in d["t"].tolist()]
    rows = [[texts[i], *_cells(d["gyr"][i]), *_cells(d["acc"][i])] for i in range(200)]
    log = read_csv(_write(tmp_path / "s.csv", ["t_s", "gx", "gy", "gz", "ax", "ay", "az"], rows))
    assert np.array_equal(log.t_ns, d["t"])
    # The float64 route would not have been exact: the test would catch a reader taking it.
    via_float = np.round(np.array([float(s) for s in texts]) * 1e9).astype(np.int64)
    assert not np.array_equal(via_float, d["t"])


@pytest.mark.parametrize("text", [
    "0", "12", "-3.5", "+7.25", ".5", "5.", "1403636580.838555648", "9.000000001",
    "1e-3", "1.5E2", "-2.5e-9", "0.0000000015", "0.0000000025", "1.00000000049", " 3.25 ",
])
def test_seconds_text_to_ns_matches_decimal(text: str) -> None:
    out = seconds_text_to_ns(np.array([text.encode()]))
    assert out.tolist() == [_exact_ns(text)]


@pytest.mark.parametrize("text", ["", "abc", "nan", "inf", "1.2.3", "--1", "1e999999"])
def test_seconds_text_to_ns_refuses_garbage(text: str) -> None:
    with pytest.raises(LogError, match="t_s"):
        seconds_text_to_ns(np.array([text.encode()]), "x.csv", "t_s")


def test_crlf_blank_lines_bom_and_unit_suffixes(tmp_path: Path) -> None:
    d = _imu(100)
    rows = [[str(d["t"][i]), *_cells(d["gyr"][i]), *_cells(d["acc"][i])] for i in range(100)]
    rows.insert(50, [""])  # a blank line in the middle
    header = ["T_NS", "gx [rad/s]", "gy [rad/s]", "gz [rad/s]", "ax [m/s^2]", "ay [m/s^2]", "az [m/s^2]"]
    path = tmp_path / "w.csv"
    _write(path, header, rows, newline="\r\n")
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    log = read_csv(path)
    assert np.array_equal(log.t_ns, d["t"])
    assert np.array_equal(log.acc_b, d["acc"])


def test_nan_gyro_is_refused_then_repaired(tmp_path: Path) -> None:
    d = _imu(120)
    rows = [[str(d["t"][i]), *_cells(d["gyr"][i]), *_cells(d["acc"][i])] for i in range(120)]
    rows[37][2] = "nan"
    rows[80][1] = ""
    path = _write(tmp_path / "n.csv", ["t_ns", "gx", "gy", "gz", "ax", "ay", "az"], rows)
    with pytest.raises(LogError, match=r"line 82, column 'gx': cannot parse an empty cell"):
        read_csv(path)
    rows[80][1] = "nan"
    _write(path, ["t_ns", "gx", "gy", "gz", "ax", "ay", "az"], rows)
    with pytest.raises(LogError, match=r"sample index 37.*gyr_b holds NaN") as e:
        read_csv(path)
    assert str(path) in str(e.value)
    log = read_csv(path, ReadOptions(repair=True))
    assert len(log) == 118
    assert log.repairs and log.repairs[0].indices == (37, 80)
    assert np.array_equal(log.t_ns, np.delete(d["t"], [37, 80]))


# -- errors ---------------------------------------------------------------------------------

def _good_rows(n: int = 50) -> list[list[str]]:
    d = _imu(n)
    return [[str(d["t"][i]), *_cells(d["gyr"][i]), *_cells(d["acc"][i])] for i in range(n)]


HEADER = ["t_ns", "gx", "gy", "gz", "ax", "ay", "az"]


def test_missing_columns_are_named_with_the_present_ones(tmp_path: Path) -> None:
    rows = [r[:5] + r[6:] for r in _good_rows()]
    path = _write(tmp_path / "m.csv", ["t_ns", "gx", "gy", "gz", "ax", "az"], rows)
    with pytest.raises(LogError, match=r"missing column\(s\) ay; present: t_ns, gx, gy, gz, ax, az") as e:
        read_csv(path)
    assert str(path) in str(e.value)
    path = _write(tmp_path / "m2.csv", ["time", *HEADER[1:]], _good_rows())
    with pytest.raises(LogError, match=r"missing column\(s\) t_ns \(or t_s\); present: time, gx"):
        read_csv(path)


def test_unparsable_cell_names_line_and_column(tmp_path: Path) -> None:
    rows = _good_rows()
    rows[9][5] = "0.1x"
    path = _write(tmp_path / "u.csv", HEADER, rows)
    with pytest.raises(LogError, match=r"u\.csv: line 11, column 'ay': cannot parse '0\.1x' as a number"):
        read_csv(path)


def test_integer_stamp_column_refuses_decimals(tmp_path: Path) -> None:
    rows = _good_rows()
    rows[3][0] = "1403636580.5"
    path = _write(tmp_path / "t.csv", HEADER, rows)
    with pytest.raises(LogError, match=r"line 5, column 't_ns'.*integer nanoseconds"):
        read_csv(path)


def test_ragged_row(tmp_path: Path) -> None:
    rows = _good_rows()
    rows[20] = rows[20][:6]
    path = _write(tmp_path / "r.csv", HEADER, rows)
    with pytest.raises(LogError, match=r"line 22 has 6 fields but the header names 7"):
        read_csv(path)


def test_empty_header_only_and_headerless_files(tmp_path: Path) -> None:
    empty = tmp_path / "e.csv"
    empty.write_text("")
    with pytest.raises(LogError, match="file is empty"):
        read_csv(empty)
    with pytest.raises(LogError, match="file is empty"):
        read_log(empty)
    only = tmp_path / "h.csv"
    only.write_text(",".join(HEADER) + "\n\n")
    with pytest.raises(LogError, match="header row but no data rows"):
        read_csv(only)
    bare = _write(tmp_path / "b.csv", _good_rows()[0], _good_rows()[1:])
    with pytest.raises(LogError, match="line 1 holds numbers, not a header row"):
        read_csv(bare)


def test_partial_groups_and_bad_optional_cells(tmp_path: Path) -> None:
    d = _imu(60)
    rows = [[*r, *_cells(d["mag"][i])] for i, r in enumerate(_good_rows(60))]
    with pytest.raises(LogError, match="magnetometer columns incomplete: mx, my present but mz missing"):
        read_csv(_write(tmp_path / "p.csv", [*HEADER, "mx", "my"], [r[:-1] for r in rows]))
    rows[12][8] = ""
    with pytest.raises(LogError, match=r"sample index 12.*magnetometer row is partly empty"):
        read_csv(_write(tmp_path / "p2.csv", [*HEADER, "mx", "my", "mz"], rows))
    rows[12][8] = "abc"
    with pytest.raises(LogError, match=r"sample index 12.*column 'my': cannot parse 'abc'"):
        read_csv(_write(tmp_path / "p3.csv", [*HEADER, "mx", "my", "mz"], rows))
    mv = [[*r, "2" if i == 5 else "1"] for i, r in enumerate(_good_rows(60))]
    with pytest.raises(LogError, match=r"sample index 5.*movement must be 0 or 1"):
        read_csv(_write(tmp_path / "p4.csv", [*HEADER, "movement"], mv))
    dup = [[*r, r[1]] for r in _good_rows(60)]
    with pytest.raises(LogError, match="columns 'gx' and 'GX' both give gx"):
        read_csv(_write(tmp_path / "p5.csv", [*HEADER, "GX"], dup))


def test_units_are_checked(tmp_path: Path) -> None:
    d = _imu(400)
    rows = [[str(d["t"][i]), *_cells(d["gyr"][i]), *_cells(d["acc"][i] / 9.80665)] for i in range(400)]
    with pytest.raises(LogError, match="looks like units of g"):
        read_csv(_write(tmp_path / "g.csv", HEADER, rows))


# -- EuRoC ----------------------------------------------------------------------------------

EUROC_IMU = ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
             "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")
EUROC_GT = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], "
            "q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], "
            "v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
            "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
            "b_a_RS_S_z [m s^-2]")


def _euroc(root: Path, n: int = 300) -> dict[str, np.ndarray]:
    d = _imu(n)
    imu_dir = root / "MH_01_easy" / "mav0" / "imu0"
    gt_dir = root / "MH_01_easy" / "mav0" / "state_groundtruth_estimate0"
    imu_dir.mkdir(parents=True)
    gt_dir.mkdir()
    lines = [EUROC_IMU] + [",".join([str(d["t"][i]), *_cells(d["gyr"][i]), *_cells(d["acc"][i])])
                           for i in range(n)]
    (imu_dir / "data.csv").write_text("\r\n".join(lines) + "\r\n")
    t_gt = d["t"][5:-5:2] + 1234
    q_gt = d["q"][5:-5:2]
    gl = [EUROC_GT] + [",".join([str(t_gt[i]), "4.688319", "-1.786938", "0.783338",
                                 *(f"{v:.6f}" for v in q_gt[i]), *["0.1"] * 9]) for i in range(t_gt.size)]
    (gt_dir / "data.csv").write_text("\n".join(gl) + "\n")
    d["t_gt"], d["q_gt"] = t_gt, np.array([[float(f"{v:.6f}") for v in r] for r in q_gt])
    return d


@pytest.mark.parametrize("which", ["sequence", "mav0"])
def test_euroc_folder_round_trip(tmp_path: Path, which: str) -> None:
    d = _euroc(tmp_path)
    folder = tmp_path / "MH_01_easy"
    if which == "mav0":
        folder = folder / "mav0"
    for log in (read_euroc(folder), read_log(folder)):
        assert np.array_equal(log.t_ns, d["t"])
        assert np.array_equal(log.gyr_b, d["gyr"])
        assert np.array_equal(log.acc_b, d["acc"])
        assert log.mag_b is None
        assert log.name == "MH_01_easy"
        assert log.truth is not None
        assert np.array_equal(log.truth.t_ns, d["t_gt"])
        qn = d["q_gt"] / np.linalg.norm(d["q_gt"], axis=1, keepdims=True)
        np.testing.assert_allclose(log.truth.q_rb_wxyz, qn, rtol=0, atol=1e-15)


def test_euroc_imu_file_read_directly(tmp_path: Path) -> None:
    d = _euroc(tmp_path)
    log = read_csv(tmp_path / "MH_01_easy" / "mav0" / "imu0" / "data.csv")
    assert np.array_equal(log.t_ns, d["t"])
    assert np.array_equal(log.gyr_b, d["gyr"])
    assert log.name == "MH_01_easy"
    assert log.truth is None


def test_euroc_errors(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="not a EuRoC/ASL folder"):
        read_euroc(tmp_path)
    _euroc(tmp_path)
    gt = tmp_path / "MH_01_easy" / "mav0" / "state_groundtruth_estimate0" / "data.csv"
    lines = gt.read_text().splitlines()
    lines[10], lines[11] = lines[11], lines[10]
    gt.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogError, match=r"state_groundtruth_estimate0/data\.csv, sample index 10: "
                                       r"ground-truth timestamps are not strictly increasing"):
        read_euroc(tmp_path / "MH_01_easy")


# -- the estimates writer -------------------------------------------------------------------

def _estimates(n: int = 500):
    rng = np.random.default_rng(7)
    t_s = np.arange(n) / 285.7142857142857 + 1e-3 * rng.random()
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    if n > 3:
        q[3] = [1.0, 0.0, 0.0, -0.0]
    extra = {
        "bgx": rng.normal(scale=1e-3, size=n) * 10.0 ** rng.integers(-20, 0, n),
        "sigma_tilt": np.abs(rng.normal(size=n)),
        "rejected": rng.random(n) < 0.1,
        "mode": rng.integers(0, 4, n).astype(np.uint8),
    }
    if n > 7:
        extra["sigma_tilt"][7] = np.nan
    return t_s, q, extra


def test_writer_output_reads_back_exactly_with_the_csv_module(tmp_path: Path) -> None:
    t_s, q, extra = _estimates()
    path = write_estimates_csv(tmp_path / "est.csv", t_s, q, extra)
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t_s", "qw", "qx", "qy", "qz", "bgx", "sigma_tilt", "rejected", "mode"]
    assert len(rows) == 1 + t_s.size
    body = rows[1:]
    assert [float(r[0]) for r in body] == t_s.tolist()
    assert [[float(c) for c in r[1:5]] for r in body] == q.tolist()
    assert [float(r[5]) for r in body] == extra["bgx"].tolist()
    sig = [float(r[6]) for r in body]
    assert np.isnan(sig[7]) and body[7][6] == "nan"
    assert sig[:7] + sig[8:] == np.delete(extra["sigma_tilt"], 7).tolist()
    assert [r[7] for r in body] == [str(int(v)) for v in extra["rejected"]]
    assert [r[8] for r in body] == [str(int(v)) for v in extra["mode"]]
    assert not config_sidecar_path(path).exists()


def test_read_estimates_csv_round_trip(tmp_path: Path) -> None:
    t_s, q, extra = _estimates()
    path = write_estimates_csv(tmp_path / "est.csv", t_s, q, extra)
    back = read_estimates_csv(path)
    assert list(back) == ["t_s", "qw", "qx", "qy", "qz", *extra]
    assert np.array_equal(back["t_s"], t_s)
    assert np.array_equal(np.column_stack([back[k] for k in ("qw", "qx", "qy", "qz")]), q)
    assert np.array_equal(back["bgx"], extra["bgx"])
    assert np.array_equal(back["sigma_tilt"], extra["sigma_tilt"], equal_nan=True)
    assert back["rejected"].dtype == np.int64 and np.array_equal(back["rejected"], extra["rejected"])
    assert back["mode"].dtype == np.int64 and np.array_equal(back["mode"], extra["mode"])
    assert back["bgx"].dtype == np.float64


def test_config_sidecar(tmp_path: Path) -> None:
    t_s, q, _ = _estimates(10)
    path = write_estimates_csv(tmp_path / "est.csv", t_s, q, config_toml='[filter]\ngyro_noise = 0.01')
    side = tmp_path / "est.csv.config.toml"
    assert side.read_text() == '[filter]\ngyro_noise = 0.01\n'
    assert path.read_text().splitlines()[0] == "t_s,qw,qx,qy,qz"
    write_estimates_csv(path, t_s, q)  # a rewrite without configuration drops the stale sidecar
    assert not side.exists()


def test_writer_refuses_bad_input(tmp_path: Path) -> None:
    t_s, q, _ = _estimates(10)
    with pytest.raises(ValueError, match=r"q_wb_wxyz must have shape \(10, 4\)"):
        write_estimates_csv(tmp_path / "a.csv", t_s, q[:, :3])
    with pytest.raises(ValueError, match=r"column 'b' must have shape \(10,\)"):
        write_estimates_csv(tmp_path / "a.csv", t_s, q, {"b": np.zeros(9)})
    with pytest.raises(ValueError, match="cannot be written"):
        write_estimates_csv(tmp_path / "a.csv", t_s, q, {"a,b": np.zeros(10)})
    with pytest.raises(ValueError, match="clashes"):
        write_estimates_csv(tmp_path / "a.csv", t_s, q, {"qw": np.zeros(10)})


def test_read_estimates_csv_errors(tmp_path: Path) -> None:
    bad = tmp_path / "x.csv"
    bad.write_text("t,qw,qx,qy,qz\n0,1,0,0,0\n")
    with pytest.raises(LogError, match="not an estimates CSV"):
        read_estimates_csv(bad)
    bad.write_text("t_s,qw,qx,qy,qz\n0,1,0,0\n")
    with pytest.raises(LogError, match=r"x\.csv"):
        read_estimates_csv(bad)
    t_s, q, _ = _estimates(0)
    empty = write_estimates_csv(tmp_path / "e.csv", t_s, q)
    assert read_estimates_csv(empty)["qw"].shape == (0,)


def test_euroc_quaternion_convention_on_published_rows(tmp_path: Path) -> None:
    """MH_01_easy's first IMU row and first ground-truth row, as published: read as
    Hamilton sensor-to-reference, the ground truth's "up" must match the accelerometer."""
    from scipy.spatial.transform import Rotation

    seq = tmp_path / "MH_01_easy" / "mav0"
    (seq / "imu0").mkdir(parents=True)
    (seq / "state_groundtruth_estimate0").mkdir()
    acc_row = "8.1476917083333333,-0.37592158333333331,-2.4026292499999999"
    gyr_row = "-0.099134701513277898,0.14730578886832138,0.02722713633111154"
    (seq / "imu0" / "data.csv").write_text(
        f"{EUROC_IMU}\n1403636579758555392,{gyr_row},{acc_row}\n1403636579763555584,{gyr_row},{acc_row}\n"
    )
    (seq / "state_groundtruth_estimate0" / "data.csv").write_text(
        f"{EUROC_GT}\n1403636580838555648,4.688319,-1.786938,0.783338,0.534108,-0.153029,-0.827383,-0.082152,"
        "-0.027876,0.033207,0.800006,-0.003172,0.021267,0.078502,-0.025266,0.136696,0.075593\n"
    )
    log = read_euroc(tmp_path / "MH_01_easy")
    w, x, y, z = log.truth.q_rb_wxyz[0]
    up_b = Rotation.from_quat([x, y, z, w]).inv().apply([0.0, 0.0, 1.0])  # reference z in the sensor frame
    a = log.acc_b[0] / np.linalg.norm(log.acc_b[0])
    assert np.degrees(np.arccos(np.clip(up_b @ a, -1, 1))) < 15.0
