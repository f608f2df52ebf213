"""Fuzzing the inputs a user hands over: mission files and flight CSVs.

The contract (issue 13): a bad input is refused with one short line naming the problem, a
good one is accepted, nothing raises anything else and nothing hangs. The examples are
derandomized and bounded, so the suite stays reproducible and quick.
"""

import math
import re
import time

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from cli import app
from vpm_taichi.flightcheck import RATE_HZ, FlightDataError, read_csv, replay
from vpm_taichi.missions import (
    MAX_DEPTH,
    MISSIONS_DIR,
    Mission,
    MissionError,
    load_mission,
    parse_mission,
    physical_problems,
)

FUZZ = settings(
    max_examples=120,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
BASE = yaml.safe_load((MISSIONS_DIR / "perch_disturbed.yaml").read_text())


def _leaves(d, path=()):
    """Dotted paths of every leaf (and list element) of a mission dict."""
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _leaves(v, (*path, i))
    yield path


_LEAF_PATHS = [p for p in _leaves(BASE) if p]
_values = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 0, -1, 1e-300, 2**70]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**80), 2**80),
    st.text(max_size=30),
    st.sampled_from([".nan", "-.inf", "1e400", "nan", "", None, True, [], {}, [[[]]]]),
    st.lists(st.floats(-1e3, 1e3), max_size=8),
)


def _set(d, path, value):
    for p in path[:-1]:
        d = d[p]
    d[path[-1]] = value


@st.composite
def _mutated_mission(draw) -> bytes:
    """The shipped disturbed mission with leaves replaced, keys added or removed; as YAML,
    sometimes with its bytes damaged."""
    data = yaml.safe_load(yaml.safe_dump(BASE))
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(_LEAF_PATHS))
        how = draw(st.sampled_from(["value", "scale", "scale", "unknown key", "delete"]))
        try:
            old = data
            for part in path:
                old = old[part]
            if how == "scale" and isinstance(old, (int, float)) and not isinstance(old, bool):
                _set(data, path, type(old)(old * draw(st.floats(0.2, 5.0))))
            elif how == "value":
                _set(data, path, draw(_values))
            elif how == "unknown key" and isinstance(data.get(path[0]), dict):
                data[path[0]][draw(st.text(min_size=1, max_size=20))] = 1
            elif how == "delete" and len(path) == 2 and isinstance(data.get(path[0]), dict):
                data[path[0]].pop(path[1], None)
        except (KeyError, IndexError, TypeError):
            pass  # an earlier mutation changed the shape under this path
    text = yaml.safe_dump(data, allow_unicode=True).encode()
    if draw(st.booleans()):
        for _ in range(draw(st.integers(1, 4))):
            i = draw(st.integers(0, len(text)))
            text = text[:i] + draw(st.binary(min_size=0, max_size=4)) + text[i + 1 :]
    return text


@st.composite
def _hostile_yaml(draw) -> bytes:
    """Alias bombs, deep nesting and binary noise of up to a few KB."""
    kind = draw(st.sampled_from(["bomb", "deep", "deep map", "binary", "self alias"]))
    if kind == "bomb":
        fan, levels = draw(st.integers(4, 12)), draw(st.integers(3, 9))
        lines = ["a0: &a0 [" + ", ".join(["lol"] * fan) + "]"]
        for i in range(1, levels):
            lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * fan) + "]")
        return ("\n".join(lines) + "\n").encode()
    if kind == "deep":
        n = draw(st.integers(MAX_DEPTH + 1, 3000))
        return ("model: " + "[" * n + "]" * n).encode()
    if kind == "deep map":
        n = draw(st.integers(MAX_DEPTH + 1, 400))
        return ("glider: " + "{a: " * n + "1" + "}" * n).encode()
    if kind == "self alias":
        return b"model: &m {bound_vortices: *m}\n"
    return draw(st.binary(min_size=1, max_size=4096))


def _check_outcome(tmp_path, text: bytes) -> None:
    p = tmp_path / "m.yaml"
    p.write_bytes(text)
    t0 = time.monotonic()
    try:
        m = load_mission(p)
    except MissionError as err:
        event("refused")
        msg = str(err)
        assert "\n" not in msg and len(msg) < 400, msg
        assert len(text) < 200 or text.decode("utf-8", "replace") not in msg
    else:
        event("accepted")
        # Accepted: every number finite and bounded, the physics consistent.
        stack = [m.model_dump()]
        while stack:
            v = stack.pop()
            if isinstance(v, dict):
                stack.extend(v.values())
            elif isinstance(v, (list, tuple)):
                stack.extend(v)
            elif isinstance(v, float):
                assert math.isfinite(v) and abs(v) <= 1e9
        assert physical_problems(m) == []
    assert time.monotonic() - t0 < 2.0  # no hang, whatever the file


@FUZZ
@given(_mutated_mission())
def test_fuzz_mutated_missions_load_or_are_refused_in_one_line(tmp_path, text):
    _check_outcome(tmp_path, text)


@settings(FUZZ, max_examples=60)
@given(_hostile_yaml())
def test_fuzz_hostile_yaml_is_refused_quickly(tmp_path, text):
    _check_outcome(tmp_path, text)


#: Fields whose values interact (declared upper bound, or 10 where none is declared).
_COUPLED = {
    ("glider", "mass"): 10.0,
    ("glider", "inertia"): 10.0,
    ("glider", "chord"): 2.0,
    ("glider", "wing_area"): 10.0,
    ("glider", "elevator_area"): 10.0,
    ("glider", "tail_arm"): 10.0,
    ("simulation", "dt"): 0.1,
    ("sitl", "truth_dt"): 0.1,
}


@st.composite
def _in_range(draw):
    key = draw(st.sampled_from(sorted(_COUPLED)))
    top = math.log10(_COUPLED[key])
    return key, 10 ** draw(st.floats(-7.0, top))


@settings(FUZZ, max_examples=80)
@given(_in_range())
def test_fuzz_in_range_values_are_consistent_or_refused_with_the_reason(sample):
    """Each value inside its declared range: accepted only when the physics holds, else
    refused naming the key that breaks it."""
    key, value = sample
    data = Mission().model_dump()
    data[key[0]][key[1]] = min(value, _COUPLED[key])
    Mission.model_validate(data)  # in its declared range, as drawn
    try:
        m = parse_mission(data, "mission x")
    except MissionError as err:
        event("refused")
        msg = str(err)
        assert msg.startswith("mission x: ") and "\n" not in msg
        assert err.key in {
            "glider.mass",
            "glider.inertia",
            "glider.chord",
            "simulation.dt",
            "sitl.truth_dt",
        }, msg
    else:
        event("accepted")
        assert physical_problems(m) == []


def test_boundary_values_of_the_issue_are_refused_with_the_reason():
    for key, value, why in [
        (("glider", "chord"), 2.0, "glider.chord 2 m is longer than the span"),
        (("simulation", "dt"), 0.1, "simulation.dt 0.1 s is longer than 0.0536 s, half"),
        (("glider", "mass"), 1e-6, "glider.mass 1e-06 kg is less than twice"),
        (("glider", "inertia"), 1e-6, "glider.inertia 1e-06 kg m² is less than twice"),
        (("sitl", "truth_dt"), 1e-6, "sitl.truth_dt 1e-06 s makes 7.7e+05 truth steps"),
    ]:
        data = Mission().model_dump()
        data[key[0]][key[1]] = value
        with pytest.raises(MissionError, match=re.escape(why)):
            parse_mission(data)


# --- flight CSVs ---------------------------------------------------------------------------


def _flight_rows(n: int = 60, rate: float = 120.0) -> list[list[float]]:
    """A plausible perch: 6 m/s, pulling up, elevator up."""
    t = np.arange(n) / rate
    return [[ti, 6 * ti, -0.5 * ti * ti, 0.6 * ti, -0.3 * ti] for ti in t]


def _csv_text(rows, header="t,x,z,theta,phi") -> str:
    return header + "\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n"


@st.composite
def _mutated_csv(draw) -> bytes:
    rows = _flight_rows(draw(st.integers(20, 90)))
    scale = draw(st.sampled_from([1.0, 1.0, 1.0, 1e3, 1e6, 1e-3, 100.0]))  # s, ms, µs, ...
    rows = [[r[0] * scale, *r[1:]] for r in rows]
    for _ in range(draw(st.integers(0, 3))):
        i, j = draw(st.integers(0, len(rows) - 1)), draw(st.integers(0, 4))
        rows[i][j] = draw(
            st.sampled_from([math.nan, math.inf, 1e300, -1e12, 0.0, 1e5]) | st.floats()
        )
    header = draw(st.sampled_from(["t,x,z,theta,phi", " T , X,Z ,Theta,PHI", "t,x,z,theta"]))
    text = _csv_text(rows, header)
    enc = draw(st.sampled_from(["utf-8", "utf-8-sig", "utf-16", "latin-1"]))
    data = text.encode(enc)
    if draw(st.booleans()):
        for _ in range(draw(st.integers(1, 5))):
            i = draw(st.integers(0, len(data)))
            data = data[:i] + draw(st.binary(max_size=3)) + data[i + 1 :]
    return data


@settings(FUZZ, max_examples=80)
@given(_mutated_csv())
def test_fuzz_flight_csvs_are_read_and_replayed_or_refused_in_one_line(tmp_path, data):
    from vpm_taichi.glider import GliderParams
    from vpm_taichi.model import VPMParams

    p = tmp_path / "f.csv"
    p.write_bytes(data)
    t0 = time.monotonic()
    try:
        traj = read_csv(p)
        comp = replay(traj, GliderParams(), VPMParams(), 0.01)
    except FlightDataError as err:
        event("refused")
        assert "\n" not in str(err) and len(str(err)) < 400, str(err)
    else:
        event("accepted")
        rate = 1 / np.median(np.diff(traj.t))
        assert RATE_HZ[0] <= rate <= RATE_HZ[1]
        for a in (comp.measured, comp.vpm, comp.flat_plate):
            assert np.isfinite(a).all()
        assert all(math.isfinite(v) for s in comp.stats().values() for v in s.values())
    assert time.monotonic() - t0 < 10.0


@pytest.mark.parametrize(
    "scale, encoding, expected",
    [
        (1.0, "utf-8-sig", None),  # Excel's BOM header is read
        (1.0, "utf-16", None),
        (1e3, "utf-8", "column 't' samples at 0.12 Hz, outside 10 Hz–10 kHz (is t in ms"),
        (1e6, "utf-8", "column 't' samples at 0.00012 Hz"),
    ],
)
def test_csv_encodings_and_time_units_through_the_cli(tmp_path, scale, encoding, expected):
    rows = [[r[0] * scale, *r[1:]] for r in _flight_rows(60)]
    p = tmp_path / "f.csv"
    p.write_bytes(_csv_text(rows).encode(encoding))
    res = CliRunner().invoke(app, ["validate", "flight", str(p), "--out", str(tmp_path / "v")])
    if expected is None:
        assert res.exit_code == 0, res.stderr
        assert "nan" not in res.stdout
    else:
        assert res.exit_code == 2 and "Traceback" not in res.stderr
        assert expected in res.stderr and len(res.stderr.strip().splitlines()) == 1
        assert not (tmp_path / "v").exists()
