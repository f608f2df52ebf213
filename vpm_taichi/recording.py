"""Rerun logging of runs: one `log_*` function per entity subtree, an explicit recording stream,
time series batched with `send_columns`, and a blueprint built from the same entity paths.

The scene is the (x, z) plane logged in 3D at y = 0 with z up. Wake vortices are red when
counter-clockwise (Γ > 0) and blue when clockwise, as in the paper's figure; disturbance
vortices are larger and green/orange.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .glider import PHI, THETA, GliderParams, X, Z
from .model import PlateLayout
from .scenarios import Run

SCENE = "world"
PLOTS = "plots"
EVENTS = "events"
CCW, CW = (220, 40, 40), (40, 80, 220)
DIST_CCW, DIST_CW = (20, 170, 60), (240, 140, 20)

#: Time-series entities under PLOTS and their units, logged by `log_loads`.
SERIES = {
    "force/normal": "N",
    "force/x": "N",
    "force/z": "N",
    "moment": "N m",
    "circulation/bound": "m²/s",
    "circulation/total": "m²/s",
    "alpha_deg": "deg",
    "lev_shedding": "flag",
    "elevator_deg": "deg",
}


def open_recording(
    path: Path, application_id: str = "vpm", blueprint: rrb.Blueprint | None = None
) -> rr.RecordingStream:
    """A recording that streams to `path` (.rrd) with a default blueprint. OSError when the
    file cannot be created (rerun raises RuntimeError for it)."""
    rec = rr.RecordingStream(application_id)
    rec.set_log_time_enabled(False)  # reproducible files
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        rec.save(path, default_blueprint=blueprint or simulate_blueprint())
    except RuntimeError as err:
        why = str(err).split(" (os error")[0].removeprefix("Failed to create file: ")
        raise OSError(0, why, str(path)) from None
    rec.log(SCENE, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    return rec


def close_recording(rec: rr.RecordingStream) -> None:
    rec.flush()
    rec.disconnect()


def simulate_blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin=SCENE, name="flow"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin=f"{PLOTS}/force", name="wing force"),
                rrb.TimeSeriesView(origin=f"{PLOTS}/circulation", name="circulation"),
                rrb.TimeSeriesView(
                    contents=[f"{PLOTS}/alpha_deg", f"{PLOTS}/elevator_deg"], name="angles"
                ),
                rrb.TimeSeriesView(
                    contents=[f"{PLOTS}/moment", f"{PLOTS}/lev_shedding"], name="moment, LEV"
                ),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def _xyz(p2: np.ndarray) -> np.ndarray:
    """(…, 2) plane points → (…, 3) at y = 0."""
    out = np.zeros((*p2.shape[:-1], 3))
    out[..., 0] = p2[..., 0]
    out[..., 2] = p2[..., 1]
    return out


def surfaces(traj: np.ndarray, glider: GliderParams, layout: PlateLayout) -> dict[str, np.ndarray]:
    """Wing (LE, TE), body (CG, hinge) and elevator (hinge, tip) segments, each (T, 2, 2)."""
    th, ph = traj[:, THETA], traj[:, PHI]
    fwd = np.stack([np.cos(th), np.sin(th)], -1)
    cg = traj[:, [X, Z]]
    ref = cg - glider.wing_arm * fwd
    le = ref + layout.reference * fwd
    te = le - layout.chord * fwd
    hinge = cg - glider.tail_arm * fwd
    tip = hinge - 2 * glider.elevator_arm * np.stack([np.cos(th + ph), np.sin(th + ph)], -1)
    return {
        "wing": np.stack([le, te], 1),
        "body": np.stack([cg, hinge], 1),
        "elevator": np.stack([hinge, tip], 1),
    }


def _time_columns(times: np.ndarray, steps: bool = True) -> list[rr.TimeColumn]:
    """The `time` index, and `step` for series with one row per step (a model step, a
    control tick); readings on their own clock (mocap, pressure, relay, replies) take only
    `time`, or their step would name another moment than the frames' step."""
    cols = [rr.TimeColumn("time", duration=times)]
    if steps:
        cols.append(rr.TimeColumn("step", sequence=np.arange(len(times))))
    return cols


def _series(
    rec: rr.RecordingStream,
    path: str,
    indexes: list[rr.TimeColumn],
    values: np.ndarray,
    style: rr.SeriesLines | rr.SeriesPoints,
) -> None:
    """One scalar time series: its style once (static), then all its values in one batch."""
    rec.log(path, style, static=True)
    rec.send_columns(
        path, indexes=indexes, columns=rr.Scalars.columns(scalars=np.asarray(values, float))
    )


def _vortex_colors(ccw: np.ndarray, disturbance: np.ndarray | bool) -> np.ndarray:
    """(n, 3) uint8 colours of n vortices: red/blue by sense of rotation (`ccw`: Γ > 0),
    green/orange for the disturbance's."""
    ccw = np.asarray(ccw, bool)[:, None]
    dist = np.broadcast_to(np.asarray(disturbance, bool), ccw.shape[:1])[:, None]
    return np.where(dist, np.where(ccw, DIST_CCW, DIST_CW), np.where(ccw, CCW, CW)).astype(np.uint8)


def log_glider(
    rec: rr.RecordingStream, run: Run, glider: GliderParams, layout: PlateLayout
) -> None:
    """Wing, body and elevator as line strips at every step, and the CG path."""
    traj = run.result.traj[0, :-1]
    idx = _time_columns(run.times)
    colors = {"wing": (20, 20, 20), "body": (120, 120, 120), "elevator": (90, 90, 90)}
    for name, seg in surfaces(traj, glider, layout).items():
        rec.log(
            f"{SCENE}/glider/{name}", rr.LineStrips3D.from_fields(colors=colors[name]), static=True
        )
        rec.send_columns(
            f"{SCENE}/glider/{name}",
            indexes=idx,
            columns=rr.LineStrips3D.columns(strips=list(_xyz(seg))).partition([1] * len(traj)),
        )
    rec.log(
        f"{SCENE}/path",
        rr.LineStrips3D([_xyz(run.result.traj[0, :, [X, Z]].T)], colors=[(150, 150, 150)]),
        static=True,
    )


def log_wake(rec: rr.RecordingStream, run: Run) -> None:
    """Wake particles coloured by sign and disturbance vortices, at every step. A snapshot
    is taken after its step: it is logged at the step's end, beside the glider there (at the
    start it showed the wake half a chord ahead of the plate that shed it)."""
    wake = run.result.wake
    if wake is None:
        return
    n = len(run.times)
    idx = [
        rr.TimeColumn("time", duration=run.times + run.dt),
        rr.TimeColumn("step", sequence=np.arange(1, n + 1)),
    ]
    w0, counts = wake.wake0, wake.count[0]
    live = np.arange(wake.x.shape[2] - w0)[None, :] < counts[:, None]
    pos = np.stack([wake.x[0, :, w0:][live], wake.z[0, :, w0:][live]], -1)
    colors = _vortex_colors(wake.gamma[0, :, w0:][live] > 0, False)
    rec.send_columns(
        f"{SCENE}/wake",
        indexes=idx,
        columns=rr.Points3D.columns(
            positions=_xyz(pos), colors=colors, radii=np.full(len(pos), 0.004)
        ).partition(counts),
    )
    active = np.repeat(wake.disturbance_active[0], 2, axis=1) != 0
    if active.any():
        dpos = np.stack([wake.x[0, :, :w0][active], wake.z[0, :, :w0][active]], -1)
        plus = np.broadcast_to(np.arange(w0) % 2 == 0, active.shape)[active]
        dcol = _vortex_colors(plus, True)
        rec.send_columns(
            f"{SCENE}/disturbance",
            indexes=idx,
            columns=rr.Points3D.columns(
                positions=_xyz(dpos), colors=dcol, radii=np.full(len(dpos), 0.015)
            ).partition(active.sum(axis=1)),
        )


def log_loads(rec: rr.RecordingStream, run: Run) -> None:
    """Force, moment, circulation, angle of attack, LEV flag and elevator as time series."""
    r = run.result
    th = r.traj[0, :-1, THETA]
    normal = np.stack([-np.sin(th), np.cos(th)], -1)
    values = {
        "force/normal": np.einsum("ti,ti->t", r.force[0], normal),
        "force/x": r.force[0, :, 0],
        "force/z": r.force[0, :, 1],
        "moment": r.moment[0],
        "circulation/bound": r.bound_circulation[0],
        "circulation/total": r.total_circulation[0],
        "alpha_deg": np.degrees(r.alpha[0]),
        "lev_shedding": r.shed[0].astype(float),
        "elevator_deg": np.degrees(r.traj[0, :-1, PHI]),
    }
    idx = _time_columns(run.times)
    for name, v in values.items():
        _series(rec, f"{PLOTS}/{name}", idx, v, rr.SeriesLines(names=f"{name} [{SERIES[name]}]"))


def log_run(rec: rr.RecordingStream, run: Run, glider: GliderParams, layout: PlateLayout) -> None:
    log_glider(rec, run, glider, layout)
    log_wake(rec, run)
    log_loads(rec, run)


def _cost_colors(costs: np.ndarray, alpha: int) -> np.ndarray:
    """Green (low cost) → red (high), on the rank of each cost."""
    rank = np.argsort(np.argsort(costs)) / max(len(costs) - 1, 1)
    return np.stack(
        [255 * rank, 200 * (1 - rank), np.full_like(rank, 60), np.full_like(rank, alpha)], -1
    ).astype(np.uint8)


def log_plan(
    rec: rr.RecordingStream,
    plan,
    sample_traj: np.ndarray | None,
    sample_costs: np.ndarray | None,
    glider: GliderParams,
    layout: PlateLayout,
) -> None:
    """A plan: the last MPPI iteration's samples as faint strips coloured by cost, the
    nominal path and its glider poses, its states and input, and the cost per iteration."""
    if sample_traj is not None:
        rec.log(
            f"{SCENE}/plan/samples",
            rr.LineStrips3D(
                [_xyz(t[:, [X, Z]]) for t in sample_traj],
                colors=_cost_colors(sample_costs, 40),
                radii=0.002,
            ),
            static=True,
        )
    x = plan.x_nominal
    rec.log(
        f"{SCENE}/plan/nominal",
        rr.LineStrips3D([_xyz(x[:, [X, Z]])], colors=[(0, 0, 0)], radii=0.006),
        static=True,
    )
    seg = surfaces(x, glider, layout)
    poses = [
        _xyz(seg[name][k]) for k in range(0, len(x), 7) for name in ("wing", "body", "elevator")
    ]
    rec.log(f"{SCENE}/plan/poses", rr.LineStrips3D(poses, colors=[(60, 60, 60)]), static=True)
    times = np.arange(len(x) - 1) * plan.dt
    idx = _time_columns(times)
    series = {
        "theta_deg": np.degrees(x[:-1, THETA]),
        "elevator_deg": np.degrees(x[:-1, PHI]),
        "x_dot": x[:-1, 4],
        "z_dot": x[:-1, 5],
        "elevator_rate": plan.u_nominal,
        "fit_residual": plan.fit_residual,
    }
    for name, v in series.items():
        _series(rec, f"{PLOTS}/plan/{name}", idx, v, rr.SeriesLines(names=name))
    costs = np.asarray(plan.cost_history, float)
    iteration = [rr.TimeColumn("iteration", sequence=np.arange(len(costs)))]
    _series(rec, f"{PLOTS}/plan/cost", iteration, costs, rr.SeriesLines(names="terminal cost J"))


SWEEP_COLORS = {"open loop": (120, 120, 120), "LS-TVLQR": (30, 120, 220), "FD-TVLQR": (220, 80, 30)}


#: Each slice's sweep timeline (its values × 1000, rounded) and where its entities go.
SWEEP_TIMELINES = {
    "xdot": "initial_xdot_mm_s",
    "zdot": "initial_zdot_mm_s",
    "theta": "initial_theta_mrad",
    "z": "initial_z_mm",
}


def log_sweep(rec: rr.RecordingStream, sweep) -> None:
    """An initial-condition sweep: each policy's closed-loop paths, final cost and error
    against the swept state (ẋ: under sweep/ on the timeline `initial_xdot_mm_s`; another
    slice under sweep_<state>/ on its SWEEP_TIMELINES one)."""
    timeline = SWEEP_TIMELINES[sweep.state]
    idx = [rr.TimeColumn(timeline, sequence=np.round(sweep.values * 1000).astype(int))]
    group = "sweep" if sweep.state == "xdot" else f"sweep_{sweep.state}"
    for name, traj in sweep.traj.items():
        key = name.lower().replace(" ", "_")
        col = SWEEP_COLORS[name]
        rec.log(
            f"{SCENE}/{group}/{key}",
            rr.LineStrips3D([_xyz(t[:, [X, Z]]) for t in traj], colors=[col], radii=0.002),
            static=True,
        )
        for what, values in (("cost", sweep.cost[name]), ("position_error_m", sweep.error[name])):
            style = rr.SeriesLines(names=name, colors=[col])
            _series(rec, f"{PLOTS}/{group}/{what}/{key}", idx, values, style)


def flight_blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin=SCENE, name="flight"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin=f"{PLOTS}/state", name="state vs reference"),
                rrb.TimeSeriesView(origin=f"{PLOTS}/elevator", name="elevator"),
                rrb.TimeSeriesView(origin=f"{PLOTS}/replan", name="replans"),
                rrb.TimeSeriesView(origin=f"{PLOTS}/pressure", name="pressure, trigger"),
                rrb.TextLogView(origin=EVENTS, name="faults"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def log_flight(rec: rr.RecordingStream, flight, glider: GliderParams, layout: PlateLayout) -> None:
    """One `vpm fly` flight: the glider (truth in SITL, else the estimate), the estimate, the
    controller's vortex model, every replan's trajectory and projection, state against
    reference, elevator, replan latency, the pressure signal and the trigger."""
    t = np.asarray(flight.t)
    if len(t):  # a flight that aborted on its first frame has no per-frame record
        est = np.asarray(flight.estimate)
        flown = np.asarray(flight.truth) if flight.truth else est
        idx = _time_columns(t)
        log_flown_glider(rec, idx, flown, glider, layout)
        log_paths(rec, flown, est, flight.target)
        log_state(rec, idx, est, np.asarray(flight.reference), flown if flight.truth else None)
        log_elevator(rec, idx, flight.phi_cmd, flight.u)
    if flight.wake:
        log_model_wake(rec, flight.wake)
    log_replans(rec, flight.replans)
    if flight.mocap:
        log_mocap(rec, np.array(flight.mocap))
    log_replan_latency(rec, flight.replans)
    log_pressure(rec, flight.pressure, flight.trigger_t)
    if flight.relay:
        log_relay(rec, np.array(flight.relay, float))
    last = [*t[-1:], *(m[0] for m in flight.mocap[-1:])]  # the last frame, or the last pose
    log_faults(rec, flight, float(max(last, default=0.0)))


def log_faults(rec: rr.RecordingStream, flight, t_end: float) -> None:
    """`events`: the planner's failure in flight (when it failed) and why the flight
    aborted (at its last frame), so the viewer says why a flight looks the way it does."""
    if flight.planner_fault is not None:
        rec.set_time("time", duration=flight.planner_fault_t)
        rec.log(EVENTS, rr.TextLog(flight.planner_fault, level=rr.TextLogLevel.ERROR))
    if flight.aborted is not None:
        rec.set_time("time", duration=t_end)
        rec.log(EVENTS, rr.TextLog(f"aborted: {flight.aborted}", level=rr.TextLogLevel.ERROR))


def log_relay(rec: rr.RecordingStream, reports: np.ndarray) -> None:
    """The relay's STATUS reports (t, good, bad, failsafe): `plots/relay/bad_frames` (frames
    whose CRC failed, cumulative) and `plots/relay/failsafe` (1: the relay held neutral)."""
    idx = _time_columns(reports[:, 0], steps=False)
    for name, col, label in (("bad_frames", 2, "bad frames"), ("failsafe", 3, "failsafe on")):
        _series(rec, f"{PLOTS}/relay/{name}", idx, reports[:, col], rr.SeriesLines(names=label))


def log_flown_glider(
    rec: rr.RecordingStream,
    idx: list[rr.TimeColumn],
    flown: np.ndarray,
    glider: GliderParams,
    layout: PlateLayout,
) -> None:
    """`world/glider/*`: wing, body and elevator of the flown states (T, 7) at every step."""
    for name, seg in surfaces(flown, glider, layout).items():
        rec.send_columns(
            f"{SCENE}/glider/{name}",
            indexes=idx,
            columns=rr.LineStrips3D.columns(strips=list(_xyz(seg))).partition([1] * len(flown)),
        )


def log_paths(rec: rr.RecordingStream, flown: np.ndarray, est: np.ndarray, target) -> None:
    """`world/path/{flown,estimate}` and the perch `world/perch`, static."""
    rec.log(
        f"{SCENE}/path/flown",
        rr.LineStrips3D([_xyz(flown[:, [X, Z]])], colors=[(0, 0, 0)]),
        static=True,
    )
    rec.log(
        f"{SCENE}/path/estimate",
        rr.LineStrips3D([_xyz(est[:, [X, Z]])], colors=[(240, 150, 0)]),
        static=True,
    )
    rec.log(
        f"{SCENE}/perch",
        rr.Points3D([[target[X], 0, target[Z]]], radii=0.03, colors=[(0, 160, 0)]),
        static=True,
    )


def log_model_wake(rec: rr.RecordingStream, wake: list) -> None:
    """`world/model_wake`: the controller's vortices at each snapshot (t, (3, n) x/z/Γ,
    disturbance pairs active), the fired disturbance pairs first."""
    wt = np.array([w[0] for w in wake])
    counts, pos, cols, radii = [], [], [], []
    for _, v, active in wake:
        n_dist = 2 * len(active)
        keep = np.ones(v.shape[1], bool)
        keep[:n_dist] = np.repeat(active != 0, 2)
        xs, zs, gs = v[0, keep], v[1, keep], v[2, keep]
        is_dist = np.arange(v.shape[1])[keep] < n_dist
        counts.append(keep.sum())
        pos.append(np.stack([xs, zs], -1))
        cols.append(_vortex_colors(gs > 0, is_dist))
        radii.append(np.where(is_dist, 0.015, 0.004))
    rec.send_columns(
        f"{SCENE}/model_wake",
        indexes=_time_columns(wt, steps=False),
        columns=rr.Points3D.columns(
            positions=_xyz(np.concatenate(pos)),
            colors=np.concatenate(cols),
            radii=np.concatenate(radii),
        ).partition(counts),
    )


def log_replans(rec: rr.RecordingStream, replans: list) -> None:
    """`world/replans/NNN` (grey when late) and `world/projected/NNN`, at each reply."""
    for r in replans:
        if r.nominal is None:
            continue
        rec.set_time("time", duration=r.t_reply)
        color = (200, 200, 200) if r.late else (30, 120, 220)
        rec.log(
            f"{SCENE}/replans/{r.id:03d}",
            rr.LineStrips3D([_xyz(r.nominal[:, [X, Z]])], colors=[color], radii=0.002),
        )
        rec.log(
            f"{SCENE}/projected/{r.id:03d}",
            rr.Points3D([_xyz(r.projected[-1, [X, Z]])], colors=[(220, 30, 30)], radii=0.01),
        )


STATE_NAMES = ["x", "z", "theta", "phi", "x_dot", "z_dot", "theta_dot"]


def log_state(
    rec: rr.RecordingStream,
    idx: list[rr.TimeColumn],
    est: np.ndarray,
    ref: np.ndarray,
    truth: np.ndarray | None,
) -> None:
    """`plots/state/NAME/{estimate,reference,truth}`: each state against the reference."""
    for i, name in enumerate(STATE_NAMES):
        for kind, series in (("estimate", est[:, i]), ("reference", ref[:, i])):
            style = rr.SeriesLines(names=f"{name} {kind}")
            _series(rec, f"{PLOTS}/state/{name}/{kind}", idx, series, style)
        if truth is not None:
            style = rr.SeriesLines(names=f"{name} truth")
            _series(rec, f"{PLOTS}/state/{name}/truth", idx, truth[:, i], style)


def log_mocap(rec: rr.RecordingStream, mocap: np.ndarray) -> None:
    """`plots/mocap/{x,z,theta}`: the motion capture's samples (n, 4) t/x/z/θ as points."""
    mt, mx, mz, mth = mocap.T
    for name, v in (("x", mx), ("z", mz), ("theta", mth)):
        style = rr.SeriesPoints(names=f"mocap {name}")
        _series(rec, f"{PLOTS}/mocap/{name}", _time_columns(mt, steps=False), v, style)


def log_elevator(rec: rr.RecordingStream, idx: list[rr.TimeColumn], phi_cmd, rate_cmd) -> None:
    """`plots/elevator/{command_deg,rate_cmd}`: the commanded angle [deg] and rate [rad/s]."""
    for name, series in (("command_deg", np.degrees(phi_cmd)), ("rate_cmd", rate_cmd)):
        _series(rec, f"{PLOTS}/elevator/{name}", idx, series, rr.SeriesLines(names=name))


def log_replan_latency(rec: rr.RecordingStream, replans: list) -> None:
    """`plots/replan/compute_ms`: each answered replan's compute time, at its request."""
    done = [r for r in replans if r.compute_s is not None]
    if done:
        _series(
            rec,
            f"{PLOTS}/replan/compute_ms",
            _time_columns(np.array([r.t_request for r in done]), steps=False),
            np.array([1e3 * r.compute_s for r in done]),
            rr.SeriesPoints(names="replan compute [ms]"),
        )


def log_pressure(rec: rr.RecordingStream, pressure: list, trigger_t: float | None) -> None:
    """`plots/pressure/pa` (the sensor's signal) and `plots/pressure/trigger` when it fired."""
    if pressure:
        pt, pp = np.array(pressure).T
        style = rr.SeriesLines(names="pressure [Pa]")
        _series(rec, f"{PLOTS}/pressure/pa", _time_columns(pt, steps=False), pp, style)
    if trigger_t is not None:
        rec.set_time("time", duration=trigger_t)
        rec.log(f"{PLOTS}/pressure/trigger", rr.TextLog("pressure trigger: ring injected"))


def log_theory(rec: rr.RecordingStream, report) -> None:
    """Wagner (against s, timeline `s_milli`) and Theodorsen (against k, `k_milli`)."""
    w = report.wagner
    for name, s, v in (("model", w["s"], w["model"]), ("wagner", w["s_phi"], w["phi"])):
        idx = [rr.TimeColumn("s_milli", sequence=np.round(s * 1000))]
        _series(rec, f"{PLOTS}/wagner/{name}", idx, v, rr.SeriesLines(names=name))
    for motion, th in report.theodorsen.items():
        idx = [rr.TimeColumn("k_milli", sequence=np.round(th["k"] * 1000).astype(int))]
        for name, z in (("model", th["model"]), ("theodorsen", th["reference"])):
            for what, v in (("amplitude", np.abs(z)), ("phase_deg", np.degrees(np.angle(z)))):
                style = rr.SeriesPoints(names=f"{motion} {what} {name}")
                _series(rec, f"{PLOTS}/theodorsen/{motion}/{what}/{name}", idx, v, style)


def log_flight_check(rec: rr.RecordingStream, comparisons) -> None:
    """Measured and predicted body-z acceleration of each replayed flight."""
    for i, c in enumerate(comparisons):
        idx = _time_columns(c.t)
        for name, v in (("measured", c.measured), ("vpm", c.vpm), ("flat_plate", c.flat_plate)):
            path = f"{PLOTS}/flight_{i:02d}/body_z_acceleration/{name}"
            _series(rec, path, idx, v, rr.SeriesLines(names=name))
