"""Filter configuration: one frozen dataclass, its TOML form, and its packing for the kernel.

Every parameter has a unit in its name or its comment. The compiled kernel takes the
numbers as one float64 vector (see :data:`PARAM_NAMES`); :meth:`FilterConfig.to_params`
packs it, so the kernel never sees Python objects and K configurations stack into a
(K, n) array for the batched run.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["PARAM_INDEX", "PARAM_NAMES", "FilterConfig", "config_path", "load_config", "profile_names"]

# the sensor profiles shipped with the package, each loaded by its name (``--config broad``)
PROFILES_DIR = Path(__file__).resolve().parent / "profiles"


@dataclass(frozen=True)
class FilterConfig:
    """All parameters of the attitude ESKF.

    Noise densities follow the continuous-time model of Sola (2017) sec. 5.4.2: the gyro's
    white noise density (rad/s/sqrt(Hz)) and its bias random walk (rad/s^2/sqrt(Hz)) are
    discretised with each step's actual dt. Measurement noises are per sample.

    The defaults describe a generic consumer or industrial MEMS IMU: round figures of the
    kind datasheets give, no lag assumed (``imu_delay = mag_delay = 0``), none of them fitted
    to one data set. For a known IMU: ``esekf calibrate`` writes a sensor profile (its noise,
    bias, magnetometer iron and lag) for ``--config``; with ground truth, ``esekf tune``.
    Shipped profiles load by name (:func:`load_config`): ``"broad"`` holds the values tuned
    on BROAD's 19 development trials, its lags included.
    """

    # -- conventions ----------------------------------------------------------------------
    convention: str = "hamilton"  # "hamilton" (q_wb, q' = 1/2 q (x) w) or "jpl" (q_bw, q' = 1/2 w (x)_J q)
    error: str = "local"  # "local": body-frame error (right); "global": world-frame error (left)
    use_mag: bool = True  # 9D; False: 6D (no heading reference)
    mag_mode: str = "heading"  # "heading": yaw-only update; "vector": full field direction
    # Project the gains so that accelerometer updates never turn the heading and magnetometer
    # updates never tilt (nor touch the bias beyond its component along up); the Joseph form
    # keeps P right for the projected gains.
    decouple: bool = True

    # -- process noise ---------------------------------------------------------------------
    # rad/s/sqrt(Hz), gyro white noise density: 0.03 deg/s/sqrt(Hz), a consumer MEMS gyro's
    # datasheet figure (0.005-0.015) with room for vibration and quantisation
    gyr_noise: float = 0.0005
    # rad/s^2/sqrt(Hz), gyro bias random walk density: a MEMS bias whose std grows as
    # gyr_bias_rw * sqrt(t), 0.2 deg/s over an hour
    gyr_bias_rw: float = 5e-05
    # sqrt(s): extra white gyro noise density per rad/s of rate, for the errors that grow
    # with the rate (scale factor, axis misalignment, timing): fast turns lose certainty.
    # Stamp jitter of std j seconds alone adds j * sqrt(rate_hz) (0.1 ms at 100 Hz: 1e-3)
    gyr_rate_noise: float = 0.0005
    # Measure the gyro's white noise at rest: the spread of its samples about each rest
    # block's mean (zru_period) gives the density, which then replaces gyr_noise in the
    # process noise (gyr_noise holds until esekf.kernel.adapt.GYR_NOISE_MIN_DOF degrees of
    # freedom are in, and wherever no rest is seen: a gyro whose per-sample noise nears
    # rest_gyr rarely holds still within it). Off by default: the white noise alone leaves
    # out what gyr_noise usually also covers in motion (scale factor, vibration), and the
    # filter then grows too sure of its heading to take an absolute aid
    gyr_noise_at_rest: bool = False
    # rad/s/sqrt(Hz), the least white noise density the rest measurement may give: a gyro
    # whose quantisation hides its noise at rest must not read as noiseless
    gyr_noise_min: float = 1e-06
    # Gyro scale-factor correction s as error states, per axis omega = (1 + s) (w_m - b)
    # (esekf.kernel.predict): prior std of each component, dimensionless (0.02: the 2 % a
    # consumer MEMS gyro's datasheet allows; 0.001 a calibrated one; tactical grades 1e-4).
    # Observable only while the body turns; best taught by the slow low-pass below. 0: no
    # scale states (the filter is exactly the one without them). Off by default: a prior
    # wide enough for a consumer gyro makes every turn an attitude uncertainty that linear
    # accelerations then fill in, which costs a good gyro more than it gives, and with these
    # states every update takes the general (slower) path
    gyr_scale_sigma: float = 0.0
    # 1/sqrt(s), random walk of the scale correction (temperature drift); 0: a constant
    gyr_scale_rw: float = 0.0
    # m/s^2: the scale learns only from accelerometer updates whose measurement (the
    # low-passed sample) has a magnitude within this of gravity: linear acceleration, which
    # the accelerometer's model cannot tell from tilt, then never becomes scale. Its other
    # updates leave the scale's estimate and variance alone and keep its correlations exact
    # (a Schmidt update): the correlation with the attitude built during a turn is cashed
    # in when the body is calm. The magnetometer's and the aids' updates teach the scale
    # (a magnet on the body is held only by gyr_scale_max). 0: every accelerometer update
    # teaches the scale
    gyr_scale_acc_dev: float = 0.2
    # rad/s: ... and while |w_m - b| is under this: a horizontal linear acceleration barely
    # changes the magnitude (by a^2 / 2g), so the tilt it fakes while the body moves would
    # pass the magnitude test; near rest it is gone. 0: no rate condition
    gyr_scale_rate: float = 0.3
    # dimensionless: the estimate is held within +-this per axis (a MEMS gyro's scale error
    # is a few percent at most); 0: unbounded
    gyr_scale_max: float = 0.05
    # s, time constant of a slow low-pass of the accelerometer that teaches the scale
    # (esekf.kernel.scale_teach) instead of the accelerometer's own updates: over it a
    # bounded velocity leaves little linear acceleration (the mean over T is dv / T), and the
    # turn the gyro gave it is modelled, so turns teach the scale; of the guards above only
    # gyr_scale_acc_dev applies, to the low-pass's magnitude. 0: the accelerometer's updates
    # teach it, under the guards
    gyr_scale_lp_tau: float = 0.0
    # m/s^2, std of what linear acceleration leaves in that low-pass, per time constant
    # (a change of velocity of 1 m/s over 10 s)
    gyr_scale_lp_noise: float = 0.1

    # -- accelerometer ---------------------------------------------------------------------
    gravity: float = 9.81  # m/s^2, magnitude used to judge linear acceleration
    # m/s^2, std of the (low-passed) accelerometer per update (at acc_rate), linear
    # acceleration included: about 0.08 g of motion left after the low-pass (the sensor's
    # own noise is far below it)
    acc_noise: float = 0.75
    # s, time constant of the accelerometer noise learned from its residuals (covariance
    # matching, esekf.kernel.adapt): the noise assumed is the larger of acc_noise and what
    # the sensor shows; 0: acc_noise alone
    acc_adapt_tau: float = 0.0
    # s, how long the (low-passed) accelerometer's error stays correlated: the learned
    # per-sample variance is scaled by the samples in this time, so that each second of
    # data, not each sample, carries the same weight at any rate
    acc_noise_time: float = 1.0
    # s, low-pass of the accelerometer in a gyro-integrated frame; 0: raw samples. Seconds:
    # linear accelerations of handled or driven sensors come and go within them
    acc_lp_tau: float = 1.0
    acc_lp_order: float = 2.0  # 1: one first-order stage; 2: two cascaded (critically damped)
    # Hz, accelerometer updates per second at most (the low-pass is fed every sample); 0:
    # every sample. Consecutive low-passed samples carry nearly the same information, so a
    # fixed update rate gives the accelerometer the same weight per second at any sample rate
    acc_rate: float = 100.0
    acc_inflation: float = 0.1  # extra std per m/s^2 that |a| departs from gravity
    acc_gate: float = 13.8  # NIS threshold (2 dof; 13.8 = 99.9 %, 30 = 1 - 3e-7); <= 0 disables it
    acc_gate_timeout: float = 2.0  # s of continuous rejection after which samples are taken anyway
    acc_saturation: float = 156.0  # m/s^2 (16 g): any axis at or beyond this is not used
    # scale of the Kalman gain's bias rows in the accelerometer update (1: the gain the model
    # gives; 0: the accelerometer never corrects the bias; below 2, or the bias overshoots)
    acc_bias_gain: float = 1.0

    # -- magnetometer ----------------------------------------------------------------------
    # rad, per-sample std of the field direction: 11 deg, for an uncompensated
    # magnetometer near electronics (its noise, residual iron, small disturbances)
    mag_noise: float = 0.2
    # Hz, magnetometer updates per second at most, each on the mean of the samples since the
    # last (turned forward over its lag); 0: every new sample
    mag_rate: float = 0.0
    # relative departure of |m| from the reference marking a disturbance
    mag_norm_tol: float = 0.5
    # rad (6 deg), departure of the dip marking a disturbance
    mag_dip_tol: float = 0.1
    mag_gate: float = 10.8  # NIS threshold (1 dof heading; 10.8 = 99.9 %); <= 0 disables the gate
    mag_gate_timeout: float = 5.0  # s of continuous gating after which samples are taken anyway
    mag_ref_tau: float = 30.0  # s, time constant refining the reference norm and dip
    mag_newref_time: float = 120.0  # s a stable new field must persist to become the reference
    # s the magnetometer sample lags the gyro (its own filtering and read-out); the field is
    # turned forward by the gyro over that time (negative: the field leads). 0: no lag
    # assumed; `esekf info` and `esekf calibrate` measure it from a log.
    mag_delay: float = 0.0
    # scale of the Kalman gain's bias rows in the magnetometer update (as acc_bias_gain; it
    # sees the bias only along up). 0: the field corrects the heading but never the bias, so
    # a disturbance the detectors miss is not learned as gyro bias and kept after it is gone
    mag_bias_gain: float = 0.0
    # Hard-iron offset o as error states (the field model m = R^T m_ref + o): prior std of
    # each component as a fraction of the first field's norm (unit-free: any magnetometer
    # unit); 0: no offset states (the filter is exactly the one without them)
    mag_offset_sigma: float = 0.0
    # random walk of the offset, a fraction of the reference field's norm per sqrt(s)
    mag_offset_rw: float = 0.0
    # how far the Earth field's direction must have turned in the body frame before the
    # offset is learned: 1 - |its mean unit direction| over mag_ref_tau seconds (0: from
    # the first sample). Until then the offset is held at its estimate: at a fixed
    # attitude an offset and a heading error give the same field, and learning one from
    # the other would turn the heading
    mag_offset_coverage: float = 0.0
    # s, forgetting time of the online hard-iron estimate (a sphere fit of the raw field that
    # never looks at the attitude, esekf.kernel.hardiron); 0: off. Minutes (300 s): a hard
    # iron is fixed to the board, so the fit may keep what the motion showed long ago. A
    # calibrated magnetometer is left as it is (the fit applies an offset only where the
    # motion shows one for sure). Not used with the offset's error states
    # (mag_offset_sigma > 0), which then take the hard iron
    mag_iron_tau: float = 300.0
    # the offset is applied once its uncertainty across the up axis (1 sigma) is below this
    # fraction of the horizontal field (0.1: about 6 deg of heading); the filter then takes
    # that uncertainty as extra magnetometer noise
    mag_iron_tol: float = 0.1

    # -- rest detection and zero-rate update ------------------------------------------------
    rest_gyr: float = 0.02  # rad/s, max deviation of the gyro from its low-pass at rest
    rest_acc: float = 0.4  # m/s^2, max deviation of the accelerometer from its low-pass at rest
    rest_max_rate: float = 0.1  # rad/s, max low-passed rate still counted as rest
    rest_time: float = 1.5  # s the conditions must hold before rest is declared
    rest_tau: float = 0.5  # s, low-pass time constant of the rest detector
    zru_noise: float = 0.01  # rad/s, per-sample std of the zero-rate measurement
    zru_period: float = 0.1  # s, zero-rate updates use the mean gyro over blocks this long

    # -- output ----------------------------------------------------------------------------
    # s the IMU's samples lag the motion they measure (the sensor's own filtering, or its
    # clock against a reference's); the reported attitude is the state turned forward over
    # that time by the bias-corrected gyro (negative: the samples lead). The state, its
    # covariance and the updates are unchanged. 0 reports the state itself; `esekf evaluate
    # --lag` measures it against ground truth.
    imu_delay: float = 0.0

    # -- initialisation --------------------------------------------------------------------
    init_tilt_sigma: float = 0.05  # rad, initial roll/pitch std
    init_heading_sigma: float = 0.2  # rad, initial heading std (9D)
    # rad/s, initial gyro bias std: 0.3 deg/s, a factory-calibrated MEMS gyro's
    # turn-on bias (a rest at the start measures it)
    init_bias_sigma: float = 0.005

    # -- guards ----------------------------------------------------------------------------
    gyr_saturation: float = 34.9  # rad/s (2000 deg/s): at or beyond this on any axis is saturated
    max_dt: float = 0.5  # s, a step longer than this is a gap: no integration, only noise

    def __post_init__(self) -> None:
        if self.convention not in ("hamilton", "jpl"):
            raise ValueError(f"convention: expected 'hamilton' or 'jpl', got {self.convention!r}")
        if self.error not in ("local", "global"):
            raise ValueError(f"error: expected 'local' or 'global', got {self.error!r}")
        if self.mag_mode not in ("heading", "vector"):
            raise ValueError(f"mag_mode: expected 'heading' or 'vector', got {self.mag_mode!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type in ("float", float):
                if not isinstance(v, int | float) or isinstance(v, bool) or not math.isfinite(v):
                    raise ValueError(f"{f.name}: expected a finite number, got {v!r}")
                if f.name not in ("acc_gate", "mag_gate", "mag_delay", "imu_delay") and v < 0:
                    raise ValueError(f"{f.name}: must not be negative, got {v!r}")
        if self.acc_lp_order not in (1.0, 2.0):
            raise ValueError(f"acc_lp_order: expected 1 or 2, got {self.acc_lp_order!r}")
        for name in ("gyr_noise", "acc_noise", "mag_noise", "zru_noise", "gravity", "max_dt",
                     "init_tilt_sigma", "init_heading_sigma", "init_bias_sigma", "rest_tau"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: must be positive, got {getattr(self, name)!r}")
        if abs(self.imu_delay) > 1.0:
            # a sensor's filtering or clock offset is milliseconds: seconds is a unit mistake
            raise ValueError(f"imu_delay: expected seconds, at most 1 either way, got {self.imu_delay!r}")
        for name in ("acc_bias_gain", "mag_bias_gain"):
            # twice the Kalman gain or more overshoots: each update then grows the bias error
            v = getattr(self, name)
            if v >= 2.0:
                raise ValueError(f"{name}: must be below 2 (a scale of the Kalman gain), got {v!r}")

    # -- kernel packing --------------------------------------------------------------------
    def to_params(self) -> np.ndarray:
        """The float64 parameter vector the compiled kernel reads (order: PARAM_NAMES)."""
        d = asdict(self)
        d["convention"] = 1.0 if self.convention == "jpl" else 0.0
        d["error"] = 1.0 if self.error == "global" else 0.0
        d["use_mag"] = 1.0 if self.use_mag else 0.0
        d["mag_mode"] = 1.0 if self.mag_mode == "vector" else 0.0
        return np.array([float(d[n]) for n in PARAM_NAMES], dtype=np.float64)

    # -- TOML ------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_toml(self, header: str | None = None) -> str:
        lines = []
        if header:
            lines += [f"# {h}" for h in header.splitlines()]
        lines.append("[filter]")
        for k, v in asdict(self).items():
            if isinstance(v, bool):
                lines.append(f"{k} = {'true' if v else 'false'}")
            elif isinstance(v, str):
                lines.append(f'{k} = "{v}"')
            else:
                lines.append(f"{k} = {float(v)!r}")
        return "\n".join(lines) + "\n"

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, source: str = "configuration") -> FilterConfig:
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(d) - set(known))
        if unknown:
            named = ", ".join(k + _did_you_mean(k, known) for k in unknown)
            raise ValueError(
                f"{source}: unknown parameter(s) {named}; `esekf config --default` lists them all"
            )
        clean = {}
        for k, v in d.items():
            t = known[k].type
            if t in ("float", float) and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            if t in ("bool", bool) and not isinstance(v, bool):
                raise ValueError(f"{source}: {k} must be true or false, got {v!r}")
            clean[k] = v
        try:
            return replace(cls(), **clean)
        except ValueError as e:
            raise ValueError(f"{source}: {e}") from None

    def with_overrides(self, **kw: Any) -> FilterConfig:
        return FilterConfig.from_dict({**asdict(self), **{k: v for k, v in kw.items() if v is not None}})


def _did_you_mean(word: str, choices) -> str:
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f" (did you mean {close[0]}?)" if close else ""


def profile_names() -> list[str]:
    """The names of the shipped sensor profiles (esekf/profiles/NAME.toml)."""
    return sorted(p.stem for p in PROFILES_DIR.glob("*.toml"))


def config_path(name: str | Path) -> Path:
    """The file a ``--config`` argument names: a file, else a shipped profile of that name.

    A file wins over a profile of the same name, so a user's ``broad`` in the working folder
    is read as given. Neither is a ValueError that lists the profiles.
    """
    path = Path(name)
    if path.is_file():
        return path
    if path.name == str(name) and str(name) in profile_names():
        return PROFILES_DIR / f"{name}.toml"
    raise ValueError(
        f"{name}: no such configuration file, nor a shipped profile (profiles: {', '.join(profile_names())})"
    )


def read_toml(path: str | Path) -> dict[str, Any]:
    """A configuration file's (or a named profile's) tables; a missing or malformed file is a
    ValueError naming it."""
    import tomllib  # here: a run without a configuration file has no use for it

    path = config_path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such configuration file") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: not valid TOML ({e})") from None


def load_config(path: str | Path) -> FilterConfig:
    """Read a TOML file of FilterConfig fields: a [filter] table, or the keys at the top level.

    ``path`` is a file or the name of a shipped profile (:func:`profile_names`: ``"broad"``
    holds the values tuned on BROAD's development trials); fields it leaves out keep
    FilterConfig()'s defaults.

    A ``[sensor]`` table (a sensor profile's calibration) is left to esekf.sensor, an
    ``[aid]`` table (aiding streams) to esekf.aid_config. Anything
    else is an error, so that a typo never leaves a parameter silently at its default:
    another table (``[filtr]``: "did you mean [filter]?"), or a key outside [filter] (a
    parameter written above the table heading).
    """
    path = config_path(path)
    data = read_toml(path)
    tables = [k for k, v in data.items() if isinstance(v, dict) and k not in PROFILE_TABLES]
    if tables:
        k = tables[0]
        close = difflib.get_close_matches(k, PROFILE_TABLES, n=1)
        hint = f" (did you mean [{close[0]}]?)" if close else ""
        raise ValueError(f"{path}: unknown table [{k}]{hint}; the parameters go in [filter] (and a "
                         "sensor profile's calibration in [sensor], aiding streams in [aid])")
    data = {k: v for k, v in data.items() if k not in ("sensor", "aid")}  # esekf.sensor, esekf.aid_config
    if "filter" not in data:
        return FilterConfig.from_dict(data, source=str(path))
    table = data["filter"]
    if not isinstance(table, dict):
        raise ValueError(f"{path}: [filter] must be a table")
    outside = [k for k in data if k != "filter"]
    if outside:
        k = outside[0]
        where = "above the [filter] heading" if k in PARAM_INDEX else "outside [filter]"
        raise ValueError(
            f"{path}: {k} is {where}" + ("" if k in PARAM_INDEX else _did_you_mean(k, PARAM_NAMES))
            + "; every parameter goes in the [filter] table"
        )
    return FilterConfig.from_dict(table, source=str(path))


PARAM_NAMES: tuple[str, ...] = tuple(f.name for f in fields(FilterConfig))
# the tables a configuration file may hold: the filter's parameters, a sensor's calibration
PROFILE_TABLES: tuple[str, ...] = ("filter", "sensor", "aid")
PARAM_INDEX: dict[str, int] = {n: i for i, n in enumerate(PARAM_NAMES)}
