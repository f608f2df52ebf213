"""`vpm validate flight`: how well the models predicted a flight (paper §V-C).

Input: `vpm fly` recordings (.rrd; their raw mocap poses, and φ from the SITL truth or the
estimate) or a motion-capture CSV. The measured body-z acceleration comes from smoothing
differentiation (Savitzky–Golay, fitted on the frames' own times) of x(t), z(t); the same
motion is replayed through the VPM (prescribed kinematics, its wake simulated along) and
through the quasi-static flat plate, and each model's body-z acceleration a·n,
n = (−sin θ, cos θ), is compared with the measured one.

CSV format (header required, SI units, one row per mocap frame, the flight's axes: x
forward along the flight, z up, θ nose-up; a z-down or y-up export reads as gravity-sized
errors): ``t, x, z, theta`` and either ``phi`` (elevator angle [rad]) or ``elevator_cmd`` (commanded
elevator angle [rad], passed through the servo model's rate limit); ``t`` strictly
increasing; no empty or non-numeric cells. Header names are matched without case or
surrounding spaces. UTF-8 (with or without the BOM Excel writes) or UTF-16 with its BOM;
anything else is refused as not text. Times are taken relative to the first row.

What is refused, each with one line naming the row, the column or the rate it found: a
sampling rate outside 10 Hz–10 kHz (a time column in ms or µs), positions beyond ±10 km,
a pitch beyond ±2π rad or an elevator angle (or command) more than 0.1 rad outside the
glider's travel (degrees, or another glider), more than `MAX_ROWS` rows, a replay longer than
`MAX_REPLAY_STEPS` model steps, and a replay whose accelerations are not finite.
"""

from __future__ import annotations

import csv
import io
import math
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from . import numpy_model
from .estimator import ServoModel
from .glider import PHI, THETA, GliderParams
from .model import VPMParams
from .rollout import Simulator

REQUIRED = ("t", "x", "z", "theta")
#: The replayed wake starts from rest: its impulsive start (Wagner's lift deficit) is left
#: out for this long whatever the replay's Δt (5 steps were 50 ms at 10 ms, 5 at 1 ms).
SKIP_S = 0.05
#: The paper's Table (undisturbed hardware perches): body-z acceleration error [m/s²].
PAPER = {"VPM": {"mean": 0.5, "std": 4.7}, "flat plate": {"mean": 3.9, "std": 5.4}}


#: Bounds on what a flight file may ask for (a perch is ~1 s at 120 Hz: ~120 rows).
MAX_CSV_BYTES = 64 * 1024 * 1024
MAX_ROWS = 1_000_000
MAX_REPLAY_STEPS = 20_000
RATE_HZ = (10.0, 10_000.0)
MAX_POSITION_M = 1e4
#: A perch pitches up to ~2.4 rad; beyond one turn the column is in degrees (or unwrapped).
MAX_PITCH_RAD = 2.0 * math.pi
#: A measured elevator angle may read this far past the glider's travel (trim, calibration).
ELEVATOR_SLACK_RAD = 0.1
MAX_ACCELERATION = 1e6  # m/s²: beyond this a replay has diverged, whatever the input


class FlightDataError(ValueError):
    """A flight file that cannot be used; str() is the one-line message."""


def _decode(raw: bytes, path: Path) -> str:
    """Text of a CSV: UTF-16 by its BOM, else UTF-8 with or without a BOM."""
    try:
        if raw[:2] in (b"\xff\xfe", b"\xfe\xff"):
            return raw.decode("utf-16")
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise FlightDataError(
            f"{path}: not a text CSV (undecodable byte 0x{raw[err.start]:02x} at offset "
            f"{err.start})"
        ) from None


def _short(value: object, limit: int = 40) -> str:
    r = repr(value)
    return r if len(r) <= limit else r[: limit - 3] + "..."


@dataclass
class Trajectory:
    """Measured motion: t, x, z, θ, φ (N,) [SI]."""

    source: str
    t: np.ndarray
    x: np.ndarray
    z: np.ndarray
    theta: np.ndarray
    phi: np.ndarray


def read_csv(path: Path, glider: GliderParams | None = None) -> Trajectory:
    """A motion-capture CSV (module docstring); `glider` gives the elevator's range and
    rate (default: the R1's)."""
    glider = glider or GliderParams()
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_CSV_BYTES + 1)
    except OSError as err:
        raise FlightDataError(f"{path}: cannot read ({err.strerror or err})") from None
    if len(raw) > MAX_CSV_BYTES:
        raise FlightDataError(f"{path}: larger than {MAX_CSV_BYTES >> 20} MiB")
    text = _decode(raw, path)
    try:
        return _parse_csv(io.StringIO(text, newline=""), path, glider)
    except csv.Error as err:  # a NUL byte, a field over the csv module's limit
        raise FlightDataError(f"{path}: not a readable CSV ({_short(str(err), 60)})") from None


def _parse_csv(f: io.StringIO, path: Path, glider: GliderParams) -> Trajectory:
    reader = csv.reader(f)
    header = [h.strip().strip("\ufeff").strip().lower() for h in next(reader, [])]
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        shown = _short(header[:8], 80)
        raise FlightDataError(f"{path}: missing column {missing[0]!r} (header: {shown})")
    elev = "phi" if "phi" in header else "elevator_cmd" if "elevator_cmd" in header else None
    if elev is None:
        raise FlightDataError(f"{path}: missing column 'phi' (or 'elevator_cmd')")
    cols = [*REQUIRED, elev]
    idx = [header.index(c) for c in cols]
    rows = []
    for n, row in enumerate(reader, start=2):
        try:
            vals = [float(row[i]) for i in idx]
        except (ValueError, IndexError):
            bad = next(
                (c for c, i in zip(cols, idx, strict=True) if i >= len(row) or not _num(row[i])),
                "?",
            )
            raise FlightDataError(f"{path}: row {n}, column {bad!r}: not a number") from None
        for c, v in zip(cols, vals, strict=True):
            if not math.isfinite(v):
                raise FlightDataError(f"{path}: row {n}, column {c!r}: {v} is not finite")
        if rows and vals[0] <= rows[-1][0]:
            raise FlightDataError(f"{path}: row {n}, column 't': time does not increase")
        _check_magnitudes(path, f"row {n}", dict(zip(cols, vals, strict=True)), glider)
        rows.append(vals)
        if len(rows) > MAX_ROWS:
            raise FlightDataError(f"{path}: more than {MAX_ROWS} rows")
    if len(rows) < 25:
        raise FlightDataError(f"{path}: {len(rows)} rows; need at least 25 frames")
    a = np.array(rows)
    a[:, 0] -= a[0, 0]  # relative times: an epoch-stamped export keeps its resolution
    if not (np.diff(a[:, 0]) > 0).all():
        raise FlightDataError(f"{path}: column 't': times too close to tell apart")
    check_sampling(str(path), a[:, 0])
    phi = a[:, 4] if elev == "phi" else _servo(a[:, 0], a[:, 4], glider.elevator_rate_max)
    return Trajectory(str(path), a[:, 0], a[:, 1], a[:, 2], a[:, 3], phi)


def _check_magnitudes(path, where: str, vals: dict[str, float], glider: GliderParams) -> None:
    for c in ("x", "z"):
        if abs(vals[c]) > MAX_POSITION_M:
            raise FlightDataError(
                f"{path}: {where}, column {c!r}: {vals[c]:g} is beyond ±{MAX_POSITION_M:g} m"
            )
    if abs(vals["theta"]) > MAX_PITCH_RAD:
        raise FlightDataError(
            f"{path}: {where}, column 'theta': {vals['theta']:g} is beyond ±2π rad (is it in "
            "degrees? it must be radians)"
        )
    for c in ("phi", "elevator_cmd"):
        lo, hi = glider.elevator_min - ELEVATOR_SLACK_RAD, glider.elevator_max + ELEVATOR_SLACK_RAD
        if c in vals and not lo <= vals[c] <= hi:
            raise FlightDataError(
                f"{path}: {where}, column {c!r}: {vals[c]:g} is outside the elevator's range "
                f"[{glider.elevator_min:g}, {glider.elevator_max:g}] rad (is it in degrees, or "
                "is the mission's glider another one?)"
            )


def check_sampling(source: str, t: np.ndarray) -> float:
    """The sampling rate [Hz] of the time column (median interval), refused outside
    `RATE_HZ`: a column in ms or µs shows up here, not as a replay that never ends."""
    rate = 1.0 / float(np.median(np.diff(t)))
    lo, hi = RATE_HZ
    if not lo * (1 - 1e-9) <= rate <= hi * (1 + 1e-9):  # 10 Hz exactly is 9.999…9 in floats
        hint = " (is t in ms or µs? it must be seconds)" if rate < lo else ""
        raise FlightDataError(
            f"{source}: column 't' samples at {rate:.3g} Hz, outside {lo:g} Hz–"
            f"{hi / 1000:g} kHz{hint}"
        )
    return rate


def _num(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _servo(t: np.ndarray, cmd: np.ndarray, rate: float) -> np.ndarray:
    """φ of a servo following the logged commands at its rate limit (no latency)."""
    servo = ServoModel(rate, latency=0.0, phi0=float(cmd[0]))
    phi = np.empty_like(cmd)
    for i, ti in enumerate(t):
        phi[i] = servo.advance(float(ti))
        servo.command(float(ti), float(cmd[i]))
    return phi


def read_recording(path: Path, mocap_latency: float = 0.0) -> Trajectory:
    """The raw mocap poses of a `vpm fly` recording, and φ (SITL truth, else the estimate).
    A pose is stamped on arrival, `mocap_latency` [s] after the glider was there, and φ at
    the control tick: the poses are moved back by it, and φ read at their capture times
    (unshifted, the replay paired each motion with φ 8 ms later: ~1 m/s² at the servo's
    rate limit)."""
    from rerun.chunk import RrdReader

    series: dict[str, tuple[list, list]] = {}
    try:
        with warnings.catch_warnings():  # its multi-line warning before our one line
            warnings.simplefilter("ignore")
            chunks = list(RrdReader(path).stream())
    except Exception as err:  # noqa: BLE001 - the reader's own error is the message
        raise FlightDataError(f"{path}: not a readable Rerun recording ({err})") from None
    for chunk in chunks:
        name = chunk.entity_path
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names or "time" not in batch.schema.names:
            continue
        ts = batch.column("time").cast("int64").to_numpy() * 1e-9  # durations in ns
        vs = [v[0] for v in batch.column("Scalars:scalars").to_pylist()]
        tt, vv = series.setdefault(name, ([], []))
        tt += ts.tolist()
        vv += vs
    need = ["/plots/mocap/x", "/plots/mocap/z", "/plots/mocap/theta"]
    for n in need:
        if n not in series:
            raise FlightDataError(f"{path}: no {n} series: not a `vpm fly` recording")
    phi_key = next(
        (k for k in ("/plots/state/phi/truth", "/plots/state/phi/estimate") if k in series), None
    )
    if phi_key is None:
        raise FlightDataError(f"{path}: no elevator angle series")

    def get(key):
        t, v = series[key]
        o = np.argsort(t)
        return np.asarray(t)[o], np.asarray(v, float)[o]

    t, x = get(need[0])
    _, z = get(need[1])
    _, th = get(need[2])
    tp, p = get(phi_key)
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, x, z, th = t[keep], x[keep], z[keep], th[keep]
    if len(t) < 25:
        raise FlightDataError(f"{path}: {len(t)} mocap frames; need at least 25")
    for name, v in (("x", x), ("z", z), ("theta", th), ("phi", p)):
        if not np.isfinite(v).all():
            raise FlightDataError(f"{path}: the {name} series is not finite")
    check_sampling(str(path), t)
    t = t - mocap_latency
    return Trajectory(str(path), t, x, z, th, np.interp(t, tp, p))


def savgol(t: np.ndarray, y: np.ndarray, window: int, order: int, deriv: int) -> np.ndarray:
    """The `deriv`-th derivative of y at each sample: Savitzky–Golay's least-squares
    polynomial of `order` over `window` samples, fitted on the true times, so a frame the
    mocap dropped (a gap of 2Δt while the wing occludes a marker) or jitter in its stamps
    biases nothing (the uniform-grid filter read a 2Δt gap as Δt: a parabola's second
    derivative came out several times too large beside it). The first and last half-window
    take the polynomial of the first and last full window, as scipy's mode="interp"."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    n, h = len(t), window // 2
    # window i spans samples [start_i, start_i + window); sample i is read from the window
    # centred on it, the edges from the first and last window
    start = np.clip(np.arange(n) - h, 0, n - window)
    idx = start[:, None] + np.arange(window)
    scale = max(float(t[-1] - t[0]) / (n - 1), 1e-300)  # times in samples: well conditioned
    tau = (t[idx] - t[:, None]) / scale  # (n, window), 0 at the sample itself
    vander = tau[..., None] ** np.arange(order + 1)  # (n, window, order + 1)
    coef = np.linalg.pinv(vander) @ y[idx][..., None]  # (n, order + 1, 1)
    return math.factorial(deriv) * coef[:, deriv, 0] / scale**deriv


@dataclass
class Comparison:
    source: str
    t: np.ndarray  # model times
    measured: np.ndarray  # body-z acceleration [m/s²]
    vpm: np.ndarray
    flat_plate: np.ndarray

    def stats(self) -> dict[str, dict[str, float]]:
        out = {}
        for name, a in (("VPM", self.vpm), ("flat plate", self.flat_plate)):
            e = a - self.measured
            out[name] = {"mean": float(e.mean()), "std": float(e.std()), "n": int(len(e))}
        return out


def replay(
    traj: Trajectory,
    glider: GliderParams,
    vpm: VPMParams,
    dt: float,
    window: int = 15,
    order: int = 3,
) -> Comparison:
    """Measured vs predicted body-z acceleration along the measured motion."""
    if window % 2 == 0 or window <= order:
        raise FlightDataError(f"window {window} must be odd and larger than the order {order}")
    t = traj.t
    if len(t) < window + 2:
        raise FlightDataError(f"{traj.source}: {len(t)} frames; the window needs {window + 2}")
    steps = (t[-1] - t[0]) / dt
    if steps > MAX_REPLAY_STEPS:
        raise FlightDataError(
            f"{traj.source}: {t[-1] - t[0]:.4g} s of flight is {steps:.3g} replay steps of "
            f"{dt:g} s (at most {MAX_REPLAY_STEPS})"
        )
    meas = {
        k: [savgol(t, y, window, order, d) for d in (0, 1, 2)]
        for k, y in (("x", traj.x), ("z", traj.z), ("theta", traj.theta))
    }
    phidot = savgol(t, traj.phi, window, order, 1)
    # Skip the window's edges, where the fit extrapolates.
    h = window // 2
    t_model = np.arange(t[h], t[-h - 1], dt)
    k = math.ceil(SKIP_S / dt - 1e-9)  # steps of the replayed wake's start, dropped below
    if len(t_model) < k + 5:
        raise FlightDataError(f"{traj.source}: too short to replay")
    kin = np.zeros((len(t_model), 7))
    for col, (key, der) in {
        0: ("x", 0),
        1: ("z", 0),
        2: ("theta", 0),
        4: ("x", 1),
        5: ("z", 1),
        6: ("theta", 1),
    }.items():
        kin[:, col] = np.interp(t_model, t, meas[key][der])
    kin[:, PHI] = np.interp(t_model, t, traj.phi)
    acc = np.stack([np.interp(t_model, t, meas["x"][2]), np.interp(t_model, t, meas["z"][2])], -1)
    normal = np.stack([-np.sin(kin[:, THETA]), np.cos(kin[:, THETA])], -1)
    measured = (acc * normal).sum(-1)
    pd = np.interp(t_model, t, phidot)
    fe, _ = numpy_model.elevator_force(kin, pd, glider)
    out = {}
    for name, wing in (("vpm", "vpm"), ("flat_plate", "flat_plate")):
        sim = Simulator(glider, replace(vpm, wing_model=wing), dt)
        res = sim.rollout(sim.initial_state(kin[0]), kinematics=kin)
        a = (res.force[0] + fe) / glider.mass - np.array([0.0, glider.gravity])
        out[name] = (a * normal).sum(-1)
    for name, a in (("measured", measured), ("VPM", out["vpm"]), ("flat plate", out["flat_plate"])):
        bad = ~np.isfinite(a[k:]) | (np.abs(a[k:]) > MAX_ACCELERATION)
        if bad.any():
            at = t_model[k:][np.argmax(bad)]
            raise FlightDataError(
                f"{traj.source}: the {name} acceleration is not finite or beyond "
                f"{MAX_ACCELERATION:g} m/s² from t = {at:.3f} s: not a glider's motion"
            )
    return Comparison(traj.source, t_model[k:], measured[k:], out["vpm"][k:], out["flat_plate"][k:])
