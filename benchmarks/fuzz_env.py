"""Fuzz the gymnasium envs' input handling: generated actions, malformed and valid, through both envs.

    python benchmarks/fuzz_env.py [--actions 10000] [--valid-fraction 0.02] [--seed 0]
                                  [--timeout 60] [--primitives] [--json out.json]

Each action is drawn from a structured family (wrong containers, shapes and dtypes, ragged and
self-referencing lists, NaN / inf / huge / tiny values, zero and parallel direction vectors,
degenerate, scaled and reflected rotations, out-of-range widths and depths, garbage 17-float
rows, Grasp objects with bad fields, misbehaving array-likes; and a share of well-formed
11-vectors, 17-float rows and Grasps at random poses, near the objects or anywhere in the action
space) and sent to ``env.step`` of ``sbgrasp/IsolatedGrasp-v0`` and ``sbgrasp/ClutterGrasp-v0`` in
turn (made by ``gym.make``, default arguments unless ``--primitives``). A few malformed
``reset`` options are mixed in. Every call runs under a SIGALRM timeout (a hang) and a
faulthandler watchdog (a hang inside C code kills the run with a traceback).

Prints: refused with GraspFormatError, executed steps, unexpected exceptions (by type, with
examples), hangs, malformed actions that were executed, valid ones that were refused,
refusals that changed the env's state, and whether every valid step right after a refusal
worked. The goal: 0 unexpected exceptions, 0 hangs, 0 misclassified, 0 state changes.
Malformed actions are refused before any simulation (microseconds); each executed one is a
real attempt (0.1-2 s), so ``--valid-fraction`` keeps them to a few percent.
"""

from __future__ import annotations

import argparse
import dataclasses
import faulthandler
import json
import signal
import sys
import tempfile
import time
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ENV_IDS = ("sbgrasp/IsolatedGrasp-v0", "sbgrasp/ClutterGrasp-v0")
GOOD_11 = np.array([0.0, 0.0, 0.6, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.05, 0.02])


class Hang(BaseException):
    """Raised by the SIGALRM handler: a call ran past the timeout (BaseException: nothing swallows it)."""


@contextmanager
def deadline(seconds: float):
    """Raise :class:`Hang` in the calling thread after ``seconds`` (SIGALRM; POSIX main thread)."""
    def _alarm(signum, frame):
        raise Hang(f"no return within {seconds:g} s")

    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    faulthandler.dump_traceback_later(3 * seconds + 30, exit=True)  # a hang SIGALRM cannot interrupt (C code)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        faulthandler.cancel_dump_traceback_later()
        signal.signal(signal.SIGALRM, old)


# ----------------------------------------------------------------------------- generated inputs
@dataclass
class Case:
    """One generated input: its family, whether it must be refused or executed, and the value."""

    family: str
    expect: str  # "refuse" | "execute" | "refuse_reset"
    value: object


def _rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 2] = -q[:, 2]
    return q


def _unit(rng) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def valid_action(rng, centre_cam: np.ndarray):
    """A well-formed action (camera frame): near the objects or anywhere in the action space."""
    if rng.random() < 0.5:
        t = centre_cam + rng.uniform(-0.08, 0.08, 3)
    else:
        t = rng.uniform(-1.9, 1.9, 3)
    a = _unit(rng) * rng.choice([1.0, 0.3, 5.0, 1e-3, 1e4])
    c = _unit(rng) * rng.choice([1.0, 0.5, 3.0])
    if abs(np.dot(a / np.linalg.norm(a), c / np.linalg.norm(c))) > 0.99:
        c = np.cross(a, _unit(rng))
    width, depth = rng.uniform(0, 0.1), rng.uniform(0, 0.04)
    if rng.random() < 0.1:
        width, depth = rng.choice([0.0, 0.1]), rng.choice([0.0, 0.04])
    vec = np.r_[t, a, c, width, depth]
    form = int(rng.integers(7))
    from sbgrasp.envs.grasp_env import rotation_from_6d
    from sbgrasp.grasp import Grasp

    R = rotation_from_6d(a, c) if form >= 4 else None
    if form == 0:
        return "valid_11_float64", vec
    if form == 1:
        return "valid_11_float32", vec.astype(np.float32)
    if form == 2:
        return "valid_11_list", [float(x) for x in vec] if rng.random() < 0.5 else tuple(vec)
    if form == 3:
        return "valid_11_batch1", vec[None]
    g = Grasp(rotation=R, translation=t, width=float(width), depth=float(depth), score=float(rng.random()),
              object_id=int(rng.choice([-1, 10_000])))
    if form == 4:
        return "valid_grasp", g
    if form == 5:
        return "valid_row17", g.to_array()
    return "valid_row17_float32", g.to_array().astype(np.float32)


class _BadArray:
    def __array__(self, *args, **kwargs):
        raise ZeroDivisionError("a broken __array__")


class _BadGetattr:
    def __getattr__(self, name):
        raise RuntimeError(f"no attribute {name} for you")


class _BadRepr:
    def __repr__(self):
        raise RuntimeError("a broken __repr__")


class _LyingSequence:
    def __len__(self):
        return 11

    def __getitem__(self, i):
        raise IndexError(i)


def _row(rng) -> np.ndarray:
    from sbgrasp.grasp import Grasp

    return Grasp(rotation=_rotation(rng), translation=rng.uniform(-0.5, 0.5, 3), width=0.05, depth=0.02).to_array()


def _malformed(rng, family: str):
    """A malformed action of ``family`` (each must raise GraspFormatError)."""
    from sbgrasp.grasp import Grasp

    good = GOOD_11.copy()
    if family == "container":
        choices = [{"t": [0, 0, 0.6]}, set(good), frozenset([1.0]), object(), (x for x in good), iter(list(good)),
                   lambda: good, None, Ellipsis, str(list(good)), "0 0 .6 0 0 1 1 0 0 .05 .02", good.tobytes(),
                   bytearray(88), memoryview(good.tobytes()), range(11), 1 + 2j, True, np.bool_(True), {1: 2}.keys(),
                   _BadArray(), _BadGetattr(), _LyingSequence(), type, print, slice(0, 11)]
        return choices[int(rng.integers(len(choices)))]
    if family == "scalar":
        return [rng.normal(), int(rng.integers(-5, 5)), np.nan, np.inf, np.float32(0.3), np.int64(11)][int(rng.integers(6))]
    if family == "wrong_length":
        n = int(rng.choice([k for k in range(41) if k not in (11, 17)]))
        arr = rng.normal(size=n).astype(rng.choice([np.float64, np.float32]))
        return arr if rng.random() < 0.7 else list(arr)
    if family == "wrong_shape":
        shapes = [(2, 11), (11, 1), (1, 1, 11), (3, 3), (0, 11), (17, 1), (2, 17), (11, 11), (1, 0), (1, 17, 1)]
        return rng.normal(size=shapes[int(rng.integers(len(shapes)))])
    if family == "ragged":
        return [[list(good[:3]), list(good[3:6])], [1.0], list(good[:5]) + [list(good[5:])],
                [good[:3], good[3:]], [[1, 2], [3]], [[]] * 11][int(rng.integers(6))]
    if family == "bad_element":
        lst = list(good)
        bad = ["0.1", None, 1j, [0.1], {"x": 1}, True, object(), b"1", _BadRepr(), np.complex64(1), "nan",
               np.array([1.0, 2.0]), 10**400, np.datetime64("2020")][int(rng.integers(14))]
        lst[int(rng.integers(11))] = bad
        return lst if rng.random() < 0.8 else tuple(lst)
    if family == "bad_dtype":
        kinds = [good.astype(complex), good.astype(np.complex64) + 1j, np.ones(11, bool), good.astype(str),
                 good.astype("S8"), np.array([None] * 11), np.array(list(good[:10]) + ["x"], dtype=object),
                 np.zeros(11, "datetime64[s]"), np.zeros(11, "timedelta64[s]"), np.zeros(11, [("a", "f8")]),
                 np.ma.masked_array(good, mask=rng.random(11) < 0.3), np.ma.masked_array(good),
                 np.ma.masked_array(_row(rng)), np.array([1j] * 17)]
        return kinds[int(rng.integers(len(kinds)))]
    if family == "non_finite":
        arr = good.copy() if rng.random() < 0.5 else _row(rng)
        idx = rng.choice(len(arr), size=int(rng.integers(1, 4)), replace=False)
        arr[idx] = rng.choice([np.nan, np.inf, -np.inf], size=len(idx))
        return arr
    if family == "huge":
        arr = good.copy()
        idx = int(rng.choice([0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10]))
        arr[idx] = float(rng.choice([1e7, 1e30, 1e200, 1.7e308, -1e200, -1e30]))  # directions: norm > 1e6
        return arr if rng.random() < 0.5 else [float(x) for x in arr]
    if family == "huge_row":
        row = _row(rng)
        col = int(rng.choice([1, 3, 4, 8, 12, 13, 14, 15]))
        row[col] = float(rng.choice([1e7, 1e30, 1e200, -1e200, 1.7e308]))
        return row
    if family == "tiny_vector":
        arr = good.copy()
        sl = slice(3, 6) if rng.random() < 0.5 else slice(6, 9)
        arr[sl] = rng.normal(size=3) * float(rng.choice([0.0, 1e-300, 5e-324, 1e-12, 1e-8]))
        return arr
    if family == "parallel":
        arr = good.copy()
        a = _unit(rng) * float(rng.choice([1.0, 1e-3, 1e3]))
        arr[3:6] = a
        arr[6:9] = a * float(rng.choice([1.0, -1.0, 2.5, -1e5, 1e-5])) + rng.normal(size=3) * 1e-12
        return arr
    if family == "overflow_closing":
        arr = good.copy()
        arr[6:9] = np.array([1e200, -1e200, 3e200]) * float(rng.choice([1.0, -1.0, 1e100]))
        if rng.random() < 0.5:
            arr[3:6] = arr[6:9][::-1]
        return arr
    if family == "width_depth":
        arr = good.copy() if rng.random() < 0.5 else _row(rng)
        w_col, d_col = (9, 10) if len(arr) == 11 else (1, 3)
        col = w_col if rng.random() < 0.5 else d_col
        limit = 0.10 if col == w_col else 0.04
        arr[col] = float(rng.choice([-1e-3, -1.0, -1e-300, limit + 1e-4, limit * 2, 0.5, 1e6]))
        return arr
    if family == "bad_rotation":
        row = _row(rng)
        R = row[4:13].reshape(3, 3)
        kind = int(rng.integers(7))
        if kind == 0:
            R = R * float(rng.choice([0.0, 0.5, 1.01, 2.0, -1.0]))
        elif kind == 1:
            R = R @ np.diag([1.0, 1.0, -1.0])
        elif kind == 2:
            R = rng.normal(size=(3, 3))
        elif kind == 3:
            R = np.outer(_unit(rng), _unit(rng))
        elif kind == 4:
            R = R + rng.normal(size=(3, 3)) * 1e-2
        elif kind == 5:
            R = np.zeros((3, 3))
        else:
            R[:, 2] = R[:, 0]
        row[4:13] = R.reshape(9)
        return row
    if family == "translation":
        arr = good.copy() if rng.random() < 0.5 else _row(rng)
        cols = slice(0, 3) if len(arr) == 11 else slice(13, 16)
        arr[cols] = rng.normal(size=3) * float(rng.choice([3.0, 10.0, 1e6]))
        arr[cols.start + int(rng.integers(3))] = float(rng.choice([2.01, -2.5, 100.0, -1e9]))
        return arr
    if family == "garbage_row":
        return rng.uniform(-1e3, 1e3, 17) if rng.random() < 0.5 else rng.normal(size=17)
    if family == "bad_object_id":
        row = _row(rng)
        row[16] = float(rng.choice([1.5, -0.5, 2.0**40, -2.0**35, 1e300]))
        return row
    if family == "bad_grasp":
        R, t = _rotation(rng), np.array([0.0, 0.0, 0.6])
        fields = dict(rotation=R, translation=t, width=0.05, depth=0.02)
        bad = [("width", "abc"), ("width", None), ("width", 1j), ("width", [0.05]), ("width", np.nan), ("width", -1.0),
               ("width", 1.0), ("width", True), ("rotation", np.eye(2)), ("rotation", np.eye(4)),
               ("rotation", "eye"), ("rotation", None), ("rotation", np.eye(3) * 2), ("rotation", [[1, 0], [0, 1, 0]]),
               ("rotation", np.eye(3).astype(complex)), ("translation", [0.0, 0.0]), ("translation", None),
               ("translation", "0 0 0"), ("translation", np.zeros((2, 2))), ("depth", 1e6), ("depth", np.nan),
               ("depth", "deep"), ("score", np.nan), ("score", "high"), ("object_id", np.nan), ("object_id", 1.5),
               ("object_id", "cube"), ("height", np.inf), ("translation", [5.0, 0.0, 0.0])]
        k, v = bad[int(rng.integers(len(bad)))]
        fields[k] = v
        return Grasp(**fields)
    if family == "huge_array":
        return [np.zeros(int(rng.choice([10**5, 10**6]))), np.zeros((1000, 17)), np.zeros((1, 10**5))][int(rng.integers(3))]
    if family == "deep_nesting":
        x: object = list(good)
        for _ in range(int(rng.integers(3, 12))):
            x = [x]
        if rng.random() < 0.3:
            y: list = []
            y.append(y)
            return y
        return x
    raise ValueError(family)


MALFORMED_FAMILIES = ("container", "scalar", "wrong_length", "wrong_shape", "ragged", "bad_element", "bad_dtype",
                      "non_finite", "huge", "huge_row", "tiny_vector", "parallel", "overflow_closing", "width_depth",
                      "bad_rotation", "translation", "garbage_row", "bad_object_id", "bad_grasp", "huge_array",
                      "deep_nesting")


def _bad_reset_options(rng):
    return [[("object", "cube17")], "object=can", 3, {"object": 3}, {"object": "no_such_object"},
            {"pose_index": "0"}, {"pose_index": -1}, {"pose_index": 1.5}, {"pose_index": True},
            {"object": None, "colour": "red"}, {"seed": 3}, {("object",): 1}, {"object": ["can"]}][int(rng.integers(13))]


def generate(rng, valid_fraction: float, reset_fraction: float, centre_cam: np.ndarray) -> Case:
    """One case: valid (executed), a malformed reset option, or a malformed action."""
    u = rng.random()
    if u < valid_fraction:
        family, action = valid_action(rng, centre_cam)
        return Case(family, "execute", action)
    if u < valid_fraction + reset_fraction:
        return Case("reset_options", "refuse_reset", _bad_reset_options(rng))
    family = MALFORMED_FAMILIES[int(rng.integers(len(MALFORMED_FAMILIES)))]
    return Case(family, "refuse", _malformed(rng, family))


# ----------------------------------------------------------------------------- the run
@dataclass
class FuzzReport:
    """What one fuzz run counted."""

    actions: int = 0
    refused: int = 0             # GraspFormatError
    executed: int = 0            # steps that ran an attempt
    reset_refused: int = 0       # malformed reset options refused with ValueError
    unexpected: int = 0          # any other exception
    hangs: int = 0
    malformed_executed: int = 0
    valid_refused: int = 0
    state_changed: int = 0       # refusals after which attempts / the last grasp differed
    after_refusal_ok: int = 0    # valid steps right after a refusal that worked
    after_refusal_failed: int = 0
    resets: int = 0
    wall_s: float = 0.0
    attempt_outcomes: dict = field(default_factory=dict)  # info["outcome"] of the executed steps -> count
    by_family: dict = field(default_factory=dict)      # family -> {outcome: count}
    examples: dict = field(default_factory=dict)       # problem -> up to 5 examples

    def ok(self) -> bool:
        return (self.unexpected == 0 and self.hangs == 0 and self.malformed_executed == 0 and self.valid_refused == 0
                and self.state_changed == 0 and self.after_refusal_failed == 0)

    def note(self, problem: str, text: str) -> None:
        self.examples.setdefault(problem, [])
        if len(self.examples[problem]) < 5:
            self.examples[problem].append(text[:300])


def _describe(value) -> str:
    try:
        text = repr(value)
    except Exception:
        text = f"<{type(value).__name__}>"
    return f"{type(value).__name__}: {text[:160]}"


def _centre_cam(env) -> np.ndarray:
    genv = env.unwrapped
    centre = np.asarray(genv.cell.config.workspace_centre_m, dtype=np.float64) + (0.0, 0.0, 0.03)
    T = genv._last_frame_T
    return T[:3, :3].T @ (centre - T[:3, 3])


def make_envs(primitives: bool, folder: Path | None = None) -> dict:
    import gymnasium as gym

    import sbgrasp  # noqa: F401  (registers the envs)

    kwargs: dict = {ENV_IDS[0]: {}, ENV_IDS[1]: {}}
    if primitives:
        from sbgrasp.assets.primitives import primitive_catalogue

        cat = primitive_catalogue(folder or Path(tempfile.mkdtemp(prefix="fuzz_env_")))
        kwargs = {ENV_IDS[0]: dict(catalogue=cat, objects=["cube17", "block", "can", "bar"]),
                  ENV_IDS[1]: dict(catalogue=cat, objects=["cube17", "block", "can", "bar", "box"], num_objects=(2, 3))}
    return {env_id: (lambda env_id=env_id: gym.make(env_id, **kwargs[env_id])) for env_id in ENV_IDS}


def run_fuzz(actions: int = 10_000, *, seed: int = 0, valid_fraction: float = 0.02, reset_fraction: float = 0.01,
             timeout_s: float = 60.0, primitives: bool = False, progress: bool = False,
             final_valid_step: bool = True) -> FuzzReport:
    """Drive ``actions`` generated inputs through both envs, alternating, then (``final_valid_step``)
    one valid action per env; see the module docstring. The final steps count in the report."""
    from sbgrasp.grasp import GraspFormatError

    rng = np.random.default_rng(seed)
    factories = make_envs(primitives)
    report = FuzzReport()
    fam: dict = {}
    t_start = time.perf_counter()
    envs, centres, pending = {}, {}, {}
    reset_seed = [seed * 100_000]

    def fresh_reset(env_id):
        reset_seed[0] += 1
        with deadline(timeout_s * 3):
            envs[env_id].reset(seed=reset_seed[0])
        report.resets += 1
        centres[env_id] = _centre_cam(envs[env_id])

    def rebuild(env_id):
        try:
            envs[env_id].close()
        except BaseException:  # noqa: BLE001 - whatever state a hang left
            pass
        envs[env_id] = factories[env_id]()
        fresh_reset(env_id)

    for env_id in ENV_IDS:
        envs[env_id] = factories[env_id]()
        fresh_reset(env_id)
        pending[env_id] = False

    def one(env_id: str, case: Case) -> None:
        env, genv = envs[env_id], envs[env_id].unwrapped
        counts = fam.setdefault(case.family, Counter())
        report.actions += 1
        attempts_before, last_before = genv.attempts, genv._last_grasp_world
        outcome, terminated, truncated = "?", False, False
        try:
            with deadline(timeout_s):
                if case.expect == "refuse_reset":
                    env.reset(options=case.value)
                    outcome = "reset_accepted"
                else:
                    _, _, terminated, truncated, info = env.step(case.value)
                    outcome = "executed"
                    report.attempt_outcomes[info["outcome"]] = report.attempt_outcomes.get(info["outcome"], 0) + 1
        except GraspFormatError as exc:
            outcome = "refused"
            if case.expect == "refuse_reset":
                outcome = "unexpected"
                report.note("GraspFormatError from reset", f"{case.family}: {_describe(case.value)} -> {exc}")
        except ValueError as exc:
            outcome = "reset_refused" if case.expect == "refuse_reset" else "unexpected"
            if outcome == "unexpected":
                report.note("ValueError", f"{env_id} {case.family}: {_describe(case.value)} -> {exc}")
        except Hang as exc:
            outcome = "hang"
            report.note("hang", f"{env_id} {case.family}: {_describe(case.value)} -> {exc}")
        except Exception as exc:  # noqa: BLE001 - the point of the fuzzer
            outcome = "unexpected"
            report.note(type(exc).__name__, f"{env_id} {case.family}: {_describe(case.value)} -> {exc!r}")
        counts[outcome] += 1
        if outcome == "refused":
            report.refused += 1
            if case.expect == "execute":
                report.valid_refused += 1
                report.note("valid refused", f"{case.family}: {_describe(case.value)}")
            if genv.attempts != attempts_before or genv._last_grasp_world is not last_before:
                report.state_changed += 1
                report.note("state changed", f"{case.family}: {_describe(case.value)}")
            pending[env_id] = True
        elif outcome == "reset_refused":
            report.reset_refused += 1
            if genv.attempts != attempts_before:
                report.state_changed += 1
        elif outcome == "reset_accepted":
            report.unexpected += 1
            report.note("bad reset options accepted", _describe(case.value))
            centres[env_id] = _centre_cam(env)
        elif outcome == "executed":
            report.executed += 1
            if case.expect != "execute":
                report.malformed_executed += 1
                report.note("malformed executed", f"{case.family}: {_describe(case.value)}")
            if pending[env_id]:
                report.after_refusal_ok += 1
                pending[env_id] = False
            if terminated or truncated:
                fresh_reset(env_id)
        elif outcome == "hang":
            report.hangs += 1
            rebuild(env_id)
        else:
            report.unexpected += 1
            if case.expect == "execute" and pending[env_id]:
                report.after_refusal_failed += 1
                pending[env_id] = False
            rebuild(env_id)

    try:
        for i in range(actions):
            env_id = ENV_IDS[i % len(ENV_IDS)]
            one(env_id, generate(rng, valid_fraction, reset_fraction, centres[env_id]))
            if progress and (i + 1) % 1000 == 0:
                print(f"  {i + 1} inputs, {report.executed} executed, {time.perf_counter() - t_start:.0f} s",
                      file=sys.stderr, flush=True)
        if final_valid_step:  # whatever came before, each env still executes a valid grasp
            for env_id in ENV_IDS:
                family, action = valid_action(rng, centres[env_id])
                one(env_id, Case(f"final_{family}", "execute", action))
    finally:
        for env in envs.values():
            env.close()
    report.wall_s = time.perf_counter() - t_start
    report.by_family = {k: dict(v) for k, v in sorted(fam.items())}
    return report


def print_report(report: FuzzReport, args_line: str) -> None:
    r = report
    print(f"fuzz_env ({args_line}): {r.actions} inputs (the last ones a valid step per env) over "
          f"{', '.join(ENV_IDS)} in {r.wall_s:.0f} s")
    print(f"  refused with GraspFormatError      {r.refused:7d}")
    print(f"  executed steps                     {r.executed:7d}  ("
          + ", ".join(f"{k} {v}" for k, v in sorted(r.attempt_outcomes.items())) + ")")
    print(f"  bad reset options -> ValueError    {r.reset_refused:7d}")
    print(f"  unexpected exceptions              {r.unexpected:7d}")
    print(f"  hangs                              {r.hangs:7d}")
    print(f"  malformed but executed             {r.malformed_executed:7d}")
    print(f"  valid but refused                  {r.valid_refused:7d}")
    print(f"  refusals that changed the state    {r.state_changed:7d}")
    print(f"  valid steps right after a refusal  {r.after_refusal_ok:7d} worked, {r.after_refusal_failed} failed")
    print(f"  resets                             {r.resets:7d}")
    print("  per family (outcome: count):")
    for family, counts in r.by_family.items():
        print(f"    {family:22s} " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    for problem, examples in r.examples.items():
        print(f"  {problem}:")
        for e in examples:
            print(f"    {e}")
    print("OK" if r.ok() else "PROBLEMS FOUND")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--actions", type=int, default=10_000, help="inputs to generate (default 10000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--valid-fraction", type=float, default=0.02,
                    help="share of well-formed actions, each executed (~0.1-2 s); default 0.02")
    ap.add_argument("--reset-fraction", type=float, default=0.01, help="share of malformed reset options")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds per call before it counts as a hang")
    ap.add_argument("--primitives", action="store_true", help="primitive test objects instead of the library")
    ap.add_argument("--json", help="also write the report here")
    args = ap.parse_args()
    report = run_fuzz(args.actions, seed=args.seed, valid_fraction=args.valid_fraction,
                      reset_fraction=args.reset_fraction, timeout_s=args.timeout, primitives=args.primitives,
                      progress=True)
    print_report(report, f"--actions {args.actions} --seed {args.seed} --valid-fraction {args.valid_fraction}"
                         + (" --primitives" if args.primitives else ""))
    if args.json:
        Path(args.json).write_text(json.dumps(dataclasses.asdict(report), indent=1))
    sys.exit(0 if report.ok() else 1)


if __name__ == "__main__":
    main()
