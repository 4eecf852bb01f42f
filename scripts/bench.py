"""Benchmark: simulator steps per second against the paper's table 1 (not a test).

Prints markdown tables. The simulator's workload is the default pour under a slow random tilt
(the rice slides and piles), timed in blocks of 2 s from a fresh pour for every batch size
(figures before 2026-12-24 averaged one pan over 20 s cycles: about 1.5x the rate of these
blocks); the envs' is whole episodes. CartPole-v1 steps/s is measured in the same run as a
reference for the machine's speed.

    python scripts/bench.py               # all sections
    python scripts/bench.py --section sim
    python scripts/bench.py --section neighbour   # the vector envs beside a busy process
    python scripts/bench.py --section transport   # the per-cell flow beside the one-object body
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import os
import subprocess
import sys
import time

import numpy as np

from granular_env import MATERIALS, Pan, PanSimulator
from granular_env.pan import ROUND_PRESETS
from granular_env.sim.packed import FLOW_STATE

PAPER_FPS = {10: 1015, 13: 620, 17: 393, 21: 203}  # MODEL.md s.7: paper table 1 (i5-2400, with rendering)


def tilt_schedule(num_envs: int, steps: int, seed: int = 0) -> np.ndarray:
    """Smooth random tilt rates (steps, B, 2) in rad/s: sweeps that cross the friction angle."""
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0, 2 * np.pi, size=(num_envs, 2))
    freq = rng.uniform(0.3, 0.8, size=(num_envs, 2))
    t = np.arange(steps)[:, None, None] / 120.0
    return 1.2 * np.sin(2 * np.pi * freq * t + phase)


BLOCK = 240  # steps (2 s at 1/120 s) per fresh pour in `sim_steps_per_second`


def sim_steps_per_second(radius: int, num_envs: int, seconds: float = 1.5, flick_every: int = 0,
                         **sim_kwargs) -> float:
    """Pan-steps/s over whole blocks of BLOCK steps, at least `seconds` of them, each block from
    a fresh pour (untimed) under the same tilt schedule, so that every batch size times the same
    mix of a pour's spreading and later sliding (one block of B=256 on the 1373-cell pan takes
    about 30 s, where one pan runs many blocks)."""
    sim = PanSimulator(Pan.round(radius), MATERIALS["fried_rice"], num_envs=num_envs, seed=0, **sim_kwargs)
    rates = tilt_schedule(num_envs, BLOCK)
    no_flick = np.zeros(num_envs)
    sim.step(rates[0], no_flick)  # compile / warm up
    steps = 0
    elapsed = 0.0
    while elapsed < seconds:
        sim.reset()
        start = time.perf_counter()
        for k in range(BLOCK):
            flick = no_flick
            if flick_every and k % flick_every == 0:
                flick = np.ones(num_envs)
            sim.step(rates[k], flick)
        elapsed += time.perf_counter() - start
        steps += BLOCK
    return steps * num_envs / elapsed


def tossing_cost(radius: int, seconds: float = 1.5) -> tuple[float, float]:
    """Two pans under the same random tilt, stepped in turn: one flicked at every step (a flick
    in flight is ignored, so it re-tosses as soon as the rice is down), one never, in blocks
    from a fresh pour as `sim_steps_per_second` times them. Returns the tossing pan's steps/s
    and its mean cost per step over the plain pan's."""
    tossed = PanSimulator(Pan.round(radius), MATERIALS["fried_rice"], num_envs=1, seed=0)
    plain = PanSimulator(Pan.round(radius), MATERIALS["fried_rice"], num_envs=1, seed=0)
    rates = tilt_schedule(1, BLOCK)
    flick, no_flick = np.ones(1), np.zeros(1)
    tossed.step(rates[0], flick)  # compile / warm up
    plain.step(rates[0], no_flick)
    toss_time = plain_time = 0.0
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        tossed.reset()
        plain.reset()
        for k in range(BLOCK):
            tic = time.perf_counter()
            tossed.step(rates[k], flick)
            toc = time.perf_counter()
            plain.step(rates[k], no_flick)
            plain_time += time.perf_counter() - toc
            toss_time += toc - tic
        steps += BLOCK
    return steps / toss_time, toss_time / plain_time


def flight_step_ratio(radius: int, flights: int = 20) -> float:
    """Median cost of a step with rice in the air over one without, on a level pan whose rice
    rests against the far rim (so the rest of the step does the same work in both)."""
    pan = Pan.round(radius)
    ys = (np.arange(pan.shape[0]) - pan.centre[1]) * pan.cell
    far = ys[np.nonzero(pan.inside.any(axis=1))[0].max()]
    wedge = np.clip(0.03 * (1.0 - (far - ys[:, None]) / 0.12), 0.0, None) * pan.inside
    sim = PanSimulator(pan, MATERIALS["fried_rice"], num_envs=1, seed=0)
    still, flick = np.zeros((1, 2)), np.ones(1)
    in_flight, at_rest = [], []
    for _ in range(flights):
        sim.reset(heights=wedge)
        for _ in range(60):  # settle, then time steps with nothing in the air
            tic = time.perf_counter()
            sim.step(still)
            at_rest.append(time.perf_counter() - tic)
        sim.step(still, flick)
        while sim.airborne[0]:
            tic = time.perf_counter()
            sim.step(still)
            in_flight.append(time.perf_counter() - tic)
    return float(np.median(in_flight) / np.median(at_rest[len(at_rest) // 2:]))


def cartpole_steps_per_second(seconds: float = 1.5) -> float:
    import gymnasium as gym

    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    action_space = env.action_space
    action_space.seed(0)
    actions = [action_space.sample() for _ in range(1000)]
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
        steps += len(actions)
    return steps / (time.perf_counter() - start)


def bench_sim(seconds: float) -> None:
    cartpole = cartpole_steps_per_second(seconds)
    print("## Simulator (steps of sim.dt = 1/120 s, fried rice, default pour, random tilt)\n")
    print(f"Reference: Gymnasium CartPole-v1 (gym.make) {cartpole:,.0f} steps/s in this run.\n")
    print("| cells | paper fps | one pan steps/s | x paper | B=256 pan-steps/s | one-pan cost vs 317 "
          "| one pan tossing steps/s | tossing cost vs plain | flight step vs rest step |")
    print("|---|---|---|---|---|---|---|---|---|")
    base = None
    for radius in ROUND_PRESETS:
        cells = Pan.round(radius).num_cells
        one = sim_steps_per_second(radius, 1, seconds)
        batch = sim_steps_per_second(radius, 256, seconds)
        tossing, toss_cost = tossing_cost(radius, seconds)
        flight_cost = flight_step_ratio(radius)
        base = base or one
        print(f"| {cells} | {PAPER_FPS[radius]} | {one:,.0f} | {one / PAPER_FPS[radius]:.0f}x | {batch:,.0f} | "
              f"{base / one:.2f}x | {tossing:,.0f} | {toss_cost:.2f}x | {flight_cost:.2f}x |")
    print("\nThe paper's own cost ratio from 317 to 1343 cells is 1015 / 203 = 5.0x (issue 11's floor for the"
          " 1373-cell row of 'one-pan cost vs 317').")
    print("Tossing: one pan flicked at every step (re-tossed as soon as the rice lands) against one never")
    print("flicked, same random tilt, stepped in turn: mean cost per step. Flight step: median step with")
    print("rice in the air (landing included) over a median step without, rice resting at the far rim.\n")


# --- env section (env engineer): Gymnasium env steps/s beside CartPole-v1 -------------------
ENV_BATCHES = (16, 256, 1024)
ONE_ENV_FLOOR = 0.33  # issue 11: one env >= 0.33x CartPole-v1 (gym.make)
B1024_FLOOR = 1.3  # issue 11: B=1024 >= 1.3x CartPole-v1's single-env steps/s


ENV_REPEATS = [3]  # measurements per env row (median reported); set by --repeats


def _interleaved_rates(workloads, seconds: float) -> list[float]:
    """For each workload (step, reset, actions, per_step, min_calls): per_step x calls of
    step() per second over at least `seconds` and `min_calls` calls, the median of ENV_REPEATS
    measurements, each from a fresh reset. The workloads take turns within every repeat, so a
    slow spell of this machine (its timings wander by 10-40% over minutes) falls on all alike and
    their ratios hold."""
    rates = [[] for _ in workloads]
    for _ in range(ENV_REPEATS[0]):
        for k, (step, reset, actions, per_step, min_calls) in enumerate(workloads):
            reset()
            step(actions[0])  # warm-up (JIT already compiled; first-touch allocations)
            steps = 0
            start = time.perf_counter()
            while time.perf_counter() - start < seconds or steps < min_calls * per_step:
                for a in actions:
                    step(a)
                steps += len(actions) * per_step
            rates[k].append(steps / (time.perf_counter() - start))
    return [float(np.median(r)) for r in rates]


def _env_rate(step, reset, actions, seconds: float, per_step: int, min_calls: int = 0) -> float:
    return _interleaved_rates([(step, reset, actions, per_step, min_calls)], seconds)[0]


def _single_env_rates(specs, seconds: float) -> list[float]:
    """One-env steps/s (gym.make) for each (env_id, zero action?, make kwargs), measured in turn."""
    import gymnasium as gym

    envs, workloads = [], []
    for env_id, zero, kwargs in specs:
        env = gym.make(env_id, **kwargs)
        env.action_space.seed(0)
        actions = [env.action_space.sample() * (0 if zero else 1) for _ in range(300)]

        def step(a, env=env):
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()

        envs.append(env)
        workloads.append((step, lambda env=env: env.reset(seed=0), actions, 1, 0))
    rates = _interleaved_rates(workloads, seconds)
    for env in envs:
        _dispose(env)
    return rates


def _dispose(env) -> None:
    """Close an env and collect it, so that the next row does not pay for its garbage (a
    CartPole vector env of 1024 envs left behind made every later garbage collection slower)."""
    env.close()
    del env
    gc.collect()


def _vector_env_rate(env_id: str, num_envs: int, seconds: float, zero: bool = False, **kwargs) -> float:
    import gymnasium as gym

    venv = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
    venv.action_space.seed(0)
    actions = [venv.action_space.sample() * (0 if zero else 1) for _ in range(20)]
    # whole episodes (the autoreset included): the batch starts, spills and resets together,
    # so a shorter window would time only the heavy start of an episode
    episode = getattr(venv, "max_episode_steps", 0)
    rate = _env_rate(venv.step, lambda: venv.reset(seed=0), actions, seconds, num_envs, min_calls=episode + 1)
    _dispose(venv)
    return rate


def _episodes_of(core):
    """A step function over core's simulator alone that pours afresh every episode (as the envs do)."""
    calls = [0]

    def step(pair):
        calls[0] += 1
        if calls[0] % (core.max_episode_steps + 1) == 0:
            core.sim.reset()
        else:
            core.sim.advance(pair[0], pair[1], core.substeps)

    return step


def gym_core(env_id: str, num_envs: int):
    """The PanCore (simulator + task) that `env_id` builds, for timing the physics alone."""
    import gymnasium as gym

    from granular_env.env import PanCore

    return PanCore(num_envs, **gym.spec(env_id).kwargs)


def bench_env(seconds: float) -> None:
    import granular_env  # noqa: F401  (registers the ids)
    from granular_env import SimParams

    env_id = "granular_env/Gather-v1"
    fine = {"params": SimParams(sim_dt=1.0 / 120.0)}
    print("## Envs (env steps/s; one step = 1/30 s, one physics step by default; autoreset included)\n")
    print("Workloads: uniform random actions from the action space (flicks included), and the zero action")
    print("(rice at rest: the env's own overhead over a settled simulator). The fine row runs")
    print("params=SimParams(sim_dt=1/120): four physics steps per env step, as v0 did before issue 4.\n")
    print("| env | one env (gym.make) | " + " | ".join(f"vector B={b}" for b in ENV_BATCHES) + " |")
    print("|---|---|" + "---|" * len(ENV_BATCHES))
    workloads = (("random actions", False, {}), ("zero action", True, {}),
                 ("random actions, fine (4 x 1/120 s)", False, fine))
    # the one-env column: CartPole and the Gather rows take turns (their ratio is the floor)
    single = _single_env_rates([("CartPole-v1", False, {})] + [(env_id, z, kw) for _, z, kw in workloads], seconds)
    cartpole = [single[0]] + [_vector_env_rate("CartPole-v1", b, seconds) for b in ENV_BATCHES]
    print("| CartPole-v1 | " + " | ".join(f"{r:,.0f}" for r in cartpole) + " |")
    rows = {}
    for (label, zero, kwargs), one in zip(workloads, single[1:]):
        rates = [one] + [_vector_env_rate(env_id, b, seconds, zero, **kwargs) for b in ENV_BATCHES]
        rows[label] = rates
        print(f"| Gather-v1, {label} | " + " | ".join(f"{r:,.0f}" for r in rates) + " |")
    physics = []
    for b in (1, *ENV_BATCHES):
        core = gym_core(env_id, b)
        rng = np.random.default_rng(0)
        actions = [rng.uniform(-1, 1, (b, 3)) for _ in range(20)]
        rates = [np.ascontiguousarray(a[:, :2] * core.max_rate) for a in actions]
        flicks = [np.ascontiguousarray(np.maximum(a[:, 2], 0.0)) for a in actions]
        pairs = list(zip(rates, flicks))
        physics.append(_env_rate(_episodes_of(core), lambda c=core: c.sim.reset(), pairs, seconds, b,
                                 min_calls=core.max_episode_steps + 1))
    print("| PanSimulator.advance alone (the same random actions, a fresh pour every episode) | "
          + " | ".join(f"{r:,.0f}" for r in physics) + " |")
    one, b1024 = rows["random actions"][0], rows["random actions"][-1]
    fine_rates = rows["random actions, fine (4 x 1/120 s)"]
    # issue 11's floors, against CartPole-v1's single-env steps/s of this run
    print(f"\nOne env vs CartPole-v1 (random actions): {one / cartpole[0]:.2f}x (floor {ONE_ENV_FLOOR}x). "
          f"B=1024 random actions: {b1024:,.0f} env-steps/s, {b1024 / cartpole[0]:.2f}x CartPole-v1's one env "
          f"(floor {B1024_FLOOR}x). Fine stepping, same run: {fine_rates[0] / cartpole[0]:.2f}x and "
          f"{fine_rates[-1] / cartpole[0]:.2f}x.\n")


# --- neighbour section: the threaded kernels beside a busy process --------------------------
NEIGHBOUR_BATCHES = (16, 256)


@contextlib.contextmanager
def busy_neighbour():
    """A `python -c "while True: pass"` process busy on one core (the last this process may
    use) while the block runs: what a learner or any other job does to an env's machine."""
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    pin = (lambda: os.sched_setaffinity(0, {cpus[-1]})) if cpus else None
    proc = subprocess.Popen([sys.executable, "-c", "while True: pass"], preexec_fn=pin)
    try:
        time.sleep(0.2)  # running before the timing starts
        yield proc
    finally:
        proc.kill()
        proc.wait()


def quiet_and_busy(workloads, seconds: float, observe=None) -> list[tuple[float, float]]:
    """(quiet, busy) rates of each workload (step, reset, actions, per_step): the median of
    ENV_REPEATS pairs; in each repeat every workload is timed without the neighbour, then with
    it, so both figures of a row meet the same spells of the machine. observe(busy) runs
    after each repeat's timings of each kind."""
    quiet, busy = [[] for _ in workloads], [[] for _ in workloads]
    for _ in range(ENV_REPEATS[0]):
        for k, workload in enumerate(workloads):
            quiet[k].append(_interleaved_rates_once(workload, seconds))
        if observe is not None:
            observe(False)
        with busy_neighbour():
            for k, workload in enumerate(workloads):
                busy[k].append(_interleaved_rates_once(workload, seconds))
            if observe is not None:
                observe(True)
    return [(float(np.median(q)), float(np.median(b))) for q, b in zip(quiet, busy)]


def _interleaved_rates_once(workload, seconds: float) -> float:
    step, reset, actions, per_step = workload
    reset()
    step(actions[0])
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        for a in actions:
            step(a)
        steps += len(actions) * per_step
    return steps / (time.perf_counter() - start)


def bench_neighbour(seconds: float) -> None:
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv

    import granular_env  # noqa: F401  (registers the ids)
    from granular_env import PanVectorEnv
    from granular_env.sim.threads import max_threads

    env_id = "granular_env/Gather-v1"
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print("## Beside a busy neighbour (Gather-v1, random actions, env steps/s)\n")
    print(f"Each row is timed alone, then with a `python -c \"while True: pass\"` process busy on one of this "
          f"machine's {cpus} CPUs (the bench starts and stops it), in turns; medians of {ENV_REPEATS[0]}. "
          f"The threaded kernels may use up to {max_threads()} threads (granular_env/sim/threads.py).\n")
    print("| workload | quiet | neighbour busy | busy / quiet | threads chosen (quiet, busy) |")
    print("|---|---|---|---|---|")
    rng = np.random.default_rng(0)
    for b in NEIGHBOUR_BATCHES:
        actions = [rng.uniform(-1, 1, (b, 3)).astype(np.float32) for _ in range(20)]
        native = PanVectorEnv(b)
        dummy = DummyVecEnv([lambda: gym.make(env_id)] * b)
        dummy.seed(0)
        chosen = {False: [], True: []}

        def native_step(a, venv=native):
            venv.step(a)

        def observe(busy, venv=native, chosen=chosen):
            chosen[busy].append(venv.sim.thread_choice.threads)

        workloads = [(native_step, lambda v=native: v.reset(seed=0), actions, b),
                     (dummy.step, dummy.reset, actions, b)]
        (nq, nb), (dq, db) = quiet_and_busy(workloads, seconds, observe)
        threads = f"{'/'.join(map(str, chosen[False]))}, {'/'.join(map(str, chosen[True]))}"
        print(f"| native PanVectorEnv B={b} | {nq:,.0f} | {nb:,.0f} | {nb / nq:.2f} | {threads} |")
        print(f"| SB3 DummyVecEnv over {b} PanEnvs | {dq:,.0f} | {db:,.0f} | {db / dq:.2f} | 1, 1 |")
        print(f"\nB={b}: native over DummyVecEnv {nq / dq:.2f}x quiet, {nb / db:.2f}x with the neighbour "
              f"(floor 1x); native busy / quiet {nb / nq:.2f} (floor 0.5).\n", flush=True)
        _dispose(native)
        dummy.close()
        del dummy
        gc.collect()
    print(f"numba threading layer: {_threading_layer()}.\n")


def _threading_layer() -> str:
    import numba

    try:
        return numba.threading_layer()
    except ValueError:  # no threaded kernel ran yet
        return f"not started ({numba.config.THREADING_LAYER})"


# --- transport section: the per-cell flow beside the one-object body -----------------------
def bench_transport(seconds: float) -> None:
    import granular_env  # noqa: F401  (registers the ids)

    print("## Transports (fried rice, default pour, the random tilt sweeps of the simulator section)\n")
    cartpole, rigid_env, flow_env = _single_env_rates(
        [("CartPole-v1", False, {}), ("granular_env/Gather-v1", False, {"transport": "rigid"}),
         ("granular_env/Gather-v1", False, {"transport": "flow"})], seconds)
    print(f"Reference: CartPole-v1 (gym.make) {cartpole:,.0f} steps/s in this run. Gather-v1, random actions, "
          f"one env: rigid {rigid_env:,.0f} ({rigid_env / cartpole:.2f}x CartPole), flow {flow_env:,.0f} "
          f"({flow_env / cartpole:.2f}x).\n")
    print("| cells | rigid, one pan steps/s | flow, one pan steps/s | flow cost vs rigid | flow's share of a "
          "step | rigid, B=256 | flow, B=256 | flow memory per pan |")
    print("|---|---|---|---|---|---|---|---|")
    for radius in ROUND_PRESETS:
        pan = Pan.round(radius)
        rates = {t: sim_steps_per_second(radius, 1, seconds, transport=t) for t in ("rigid", "flow")}
        batch = {t: sim_steps_per_second(radius, 256, seconds, transport=t) for t in ("rigid", "flow")}
        cost = rates["rigid"] / rates["flow"]
        H, W = pan.shape
        # the flow's grids (face velocities, rolling layer); each thread's FLOW_WORK grids come on top,
        # shared by its pans
        memory = FLOW_STATE.size * H * W * 8
        print(f"| {pan.num_cells} | {rates['rigid']:,.0f} | {rates['flow']:,.0f} | {cost:.1f}x | "
              f"{1 - 1 / cost:.0%} | {batch['rigid']:,.0f} | {batch['flow']:,.0f} | {memory / 1024:.1f} KiB |")
    print("\nThe flow's share of a step is 1 - t_rigid / t_flow: the rigid body's own transport costs little.\n")


SECTIONS = {"sim": bench_sim, "env": bench_env, "neighbour": bench_neighbour, "transport": bench_transport}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--section", choices=["all", *SECTIONS], default="all")
    parser.add_argument("--seconds", type=float, default=1.5, help="time per measurement")
    parser.add_argument("--repeats", type=int, default=3, help="env section: measurements per row (median)")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    if not 0 < args.seconds < float("inf"):  # NaN too: a measurement of no time divides by zero
        parser.error(f"--seconds must be a finite number of seconds > 0, got {args.seconds}")
    ENV_REPEATS[0] = args.repeats
    for name, section in SECTIONS.items():
        if args.section in ("all", name):
            section(args.seconds)


if __name__ == "__main__":
    main()
