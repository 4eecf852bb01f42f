"""Training: `train` runs PPO on a Ray cluster (or a local one) and writes the run directory
that agents/sb3's train writes (checkpoint, curves, evaluation, video, train.txt)."""

from __future__ import annotations

import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from granular_env import ENV_IDS

from .checkpoints import (
    REWARD_SCALE,
    check_reward_discount,
    checkpoint_path,
    checkpoint_run,
    checkpoint_steps,
    save_checkpoint,
)
from .checks import require_ray
from .cluster import LOOPBACK_HOSTS, env_runner_report, use_loopback_only, worker_runtime_env
from .curriculum import RunnerTasks, take_runner_episodes
from .envs import NORMALIZE_REWARD
from .module import RLlibPolicy
from .ppo import check_counts, ppo_config
from .rewards import check_reward_gamma, runners_reward_scale, set_runners_reward_scale


def result_row(result: dict, ended: Iterable[tuple[bool, float]] = ()) -> tuple[int, float, float, int]:
    """(env steps sampled so far, mean return, success rate, episodes) of one train() `result`
    and the episodes the EnvRunners `ended` in it, (success, return) each, the return the env's
    rewards' sum before any scaling: SB3's curve row of one rollout (agents.sb3's CurveRecorder).
    NaN while none has ended."""
    runners = result.get("env_runners", {})
    steps = int(result.get("num_env_steps_sampled_lifetime", runners.get("num_env_steps_sampled_lifetime", 0)))
    episodes = list(ended)
    success = float(np.mean([s for s, _ in episodes])) if episodes else float("nan")
    mean_return = float(np.mean([r for _, r in episodes])) if episodes else float("nan")
    return steps, mean_return, success, len(episodes)


def train(
    task: str,
    timesteps: int,
    seed: int = 0,
    *,
    num_env_runners: int = 1,
    num_envs_per_env_runner: int = 16,
    run_dir: str | Path | None = None,
    address: str | None = None,
    num_cpus: int | None = None,
    ship_code: bool = False,
    evaluation_episodes: int = 100,
    video: bool = True,
    video_format: str | None = None,
    verbose: bool = False,
    curriculum: bool | dict = True,
    env_config: dict | None = None,
    resume: str | Path | None = None,
    checkpoint_freq: int = 50_000,
    **ppo_kwargs: Any,
) -> Path:
    """Train PPO on `task` for at least `timesteps` env steps; returns the run directory.

    Connects to the Ray cluster at `address` (None: starts a local one with `num_cpus`).
    Ray's workers import this checkout (PYTHONPATH), or, with `ship_code`, get granular_env/
    and agents/ uploaded (a cluster whose nodes do not have the package installed).
    Writes into run_dir (default runs/<task>-rllib-ppo-<seed>/) what agents.sb3's train
    does: checkpoint/ (the Algorithm; `RLlibPolicy.load` reads its RLModule), curve.csv and
    learning_curve.png (mean return and success rate of the episodes ended in each iteration,
    as agents.sb3's of each rollout), eval.md (agents.sb3's evaluate, `evaluation_episodes` seeded episodes in
    env_config's envs), eval.mp4, train.txt (steps, seconds, env steps/s, which nodes sampled).
    `curriculum` as agents.sb3's train's (True: the file's stages for Toss and
    Serve, in curriculum.csv; False: none; a dict: StageSchedule's arguments), decided after
    each iteration on the episodes every EnvRunner ended (agents/rllib/curriculum.py).
    checkpoints/checkpoint_<steps>_steps/ each `checkpoint_freq` env steps (0: none) outlive a
    run that dies. `resume` (one of them, or a run's checkpoint/) trains `timesteps` more env
    steps from its Algorithm state, its run's curve and curriculum stage, as agents.sb3's train
    does; a decaying learning rate then ends at the resumed run's last step."""
    require_ray()
    import ray

    settings = {"num_env_runners": num_env_runners, "num_envs_per_env_runner": num_envs_per_env_runner, **ppo_kwargs}
    config, stages, begun, run_dir = _planned(task, timesteps, seed, checkpoint_freq, resume, curriculum, settings,
                                              env_config, run_dir)  # fmt: skip
    started_ray = _start_ray(address, num_cpus, verbose, ship_code)
    try:
        resumed = (Path(resume), begun) if resume is not None else None
        rows, elapsed, runners, checkpoint = _run(config, timesteps, run_dir, verbose, stages, resumed, checkpoint_freq)
    finally:
        if started_ray:
            ray.shutdown()
    run = f"task={task} algo=rllib-ppo seed={seed} timesteps={rows[-1][0]} num_env_runners={num_env_runners} "
    run += f"num_envs_per_env_runner={num_envs_per_env_runner}" + (f" resumed_at={begun}" if resume else "")
    video_of = {"seed": seed, "format": video_format, **_env_options(config)} if video else None
    evaluation_of = {"episodes": evaluation_episodes, **_env_options(config)}
    _write_run(run_dir, task, rows, RLlibPolicy.load(checkpoint), evaluation_of, video_of, run, (elapsed, begun),
               runners)  # fmt: skip
    return run_dir


def _planned(
    task: str,
    timesteps: Any,
    seed: int,
    checkpoint_freq: Any,
    resume: Any,
    curriculum: Any,
    settings: dict,
    env_config: dict | None,
    run_dir: str | Path | None,
) -> tuple[Any, dict | None, int, Path]:
    """(the PPOConfig, the curriculum's StageSchedule arguments or None, the env steps a resumed
    checkpoint was saved at or 0, the run folder, made), every argument checked before Ray
    starts (a resume into its own folder by `made_run_dir`)."""
    from agents.sb3.curriculum import curriculum_arguments
    from agents.sb3.curves import made_run_dir

    check_counts(timesteps=(timesteps, 1), checkpoint_freq=(checkpoint_freq, 0))
    mode = (env_config or {}).get("action_mode", "rates")
    scaled = (env_config or {}).get(NORMALIZE_REWARD) not in (None, False)
    begun = checkpoint_steps(resume, task, mode, scaled) if resume is not None else 0
    stages = curriculum_arguments(task, curriculum)
    config = ppo_config(task, seed=seed, timesteps=begun + int(timesteps), env_config=env_config, **settings)
    check_stages(stages, config)
    if resume is not None:
        check_reward_discount(resume, config.env_config.get(NORMALIZE_REWARD))
    folder = made_run_dir(run_dir, f"{task}-rllib-ppo-{seed}", resume, begun)
    return config, stages, begun, folder


def _start_ray(address: str | None, num_cpus: int | None, verbose: bool, ship_code: bool) -> bool:
    """Connect to (or start) Ray unless this process already did; whether it was started here."""
    import ray

    if ray.is_initialized():
        return False
    if address is None or address.rsplit(":", 1)[0] in LOOPBACK_HOSTS:
        use_loopback_only()
    # "local": a new Ray of its own even where a `ray start` cluster was started before
    ray.init(
        address=address or "local",
        num_cpus=num_cpus if address is None else None,
        include_dashboard=False,
        log_to_driver=verbose,
        configure_logging=False,
        runtime_env=worker_runtime_env(ship_code),
    )
    return True


def _run(
    config: Any,
    timesteps: int,
    run_dir: Path,
    verbose: bool,
    stages: dict | None = None,
    resume: tuple[Path, int] | None = None,
    checkpoint_freq: int = 0,
) -> tuple[list, float, list[dict], Path]:
    """Build the Algorithm and train it for `timesteps` env steps: (rows of `result_row`,
    seconds, `env_runner_report`, the checkpoint saved in run_dir/checkpoint). curve.csv is
    written again after every iteration, so a run cut short keeps its curve, and with
    `checkpoint_freq` a checkpoint is saved each time the env steps pass a multiple of it
    (`checkpoint_path`). With `stages` (StageSchedule's arguments), every EnvRunner's task
    starts at the first stage, and the schedule decides after each iteration (curriculum.csv at
    each change). `resume`: (a checkpoint folder, its env steps): the Algorithm restored from
    it goes on from there, with its run's curve and curriculum stage up to those steps."""
    import torch

    from agents.sb3.curriculum import CURRICULUM_CSV, StageSchedule, read_curriculum_csv
    from agents.sb3.curves import earlier_run_dir, read_curve_csv

    torch.set_num_threads(1)  # the learner here, as agents.sb3's: a second contends with numba's threads
    algo = config.build_algo()
    try:
        begun, earlier = 0, None
        if resume is not None:
            algo.restore_from_path(Path(resume[0]).resolve())
            _restore_reward_scale(algo, resume[0])
            begun, earlier = resume[1], earlier_run_dir(resume[0])
        rows = read_curve_csv(earlier / "curve.csv", begun) if earlier is not None else []
        schedule = tasks = None
        if stages is not None:
            done = read_curriculum_csv(earlier / CURRICULUM_CSV, begun) if earlier is not None else []
            schedule = StageSchedule(**stages, path=run_dir / CURRICULUM_CSV, rows=done)
            tasks = RunnerTasks(algo, _reference_task(config))
            schedule.begin(tasks, begun)
        start, steps = time.perf_counter(), begun
        while steps < begun + timesteps:
            before, steps = steps, _iteration(algo, rows, run_dir, schedule, tasks, verbose)
            if checkpoint_freq and steps // checkpoint_freq > before // checkpoint_freq:
                save_checkpoint(algo, checkpoint_path(run_dir, steps), _run_record(config, algo), steps)
        elapsed = time.perf_counter() - start
        runners = env_runner_report(algo)
        checkpoint = save_checkpoint(algo, run_dir / "checkpoint", _run_record(config, algo), steps)
    finally:  # its actors stop with it, also when training fails (a caller's Ray goes on)
        algo.stop()
    return rows, elapsed, runners, checkpoint


def _iteration(algo: Any, rows: list, run_dir: Path, schedule: Any, tasks: Any, verbose: bool) -> int:
    """One `algo.train()`: its row (over the episodes the EnvRunners ended in it) appended to
    `rows` and curve.csv, the curriculum fed (where `schedule` is not None); the env steps
    sampled so far."""
    from agents.sb3 import write_curve_csv

    result, ended = algo.train(), take_runner_episodes(algo, tasks)
    row = result_row(result, ended)
    steps, mean_return, success, episodes = row
    rows.append(row)
    write_curve_csv(_ended(rows), run_dir / "curve.csv")
    if schedule is not None:
        schedule.record([flag for flag, _ in ended])
        if schedule.update(tasks, steps) and verbose:
            print(f"{steps} env steps: curriculum stage {schedule.stage}: {schedule.rows[-1][2]}", flush=True)
    if verbose:
        print(f"{steps} env steps: mean return {mean_return:.1f}, success {success:.2f} ({episodes} episodes)",
              flush=True)  # fmt: skip
    return steps


def _task_name(config: Any) -> str:
    return config.env.rsplit("/", 1)[-1]


def _run_record(config: Any, algo: Any) -> dict:
    """What a checkpoint's policy acts in (the task and the EnvRunners' action_mode) and, where
    the config scales the rewards, its discount and the EnvRunners' reward statistics (none
    where no runner answered) that a resumed run goes on with."""
    env_config = dict(config.env_config)
    record = {"task": _task_name(config), "action_mode": env_config.get("action_mode", "rates")}
    gamma = check_reward_gamma(env_config.get(NORMALIZE_REWARD))
    return record if gamma is None else {**record, REWARD_SCALE: {"gamma": gamma, **(runners_reward_scale(algo) or {})}}


def _restore_reward_scale(algo: Any, checkpoint: Path) -> None:
    """The reward statistics saved with `checkpoint` into every EnvRunner (one saved before
    2026-12-24, or without scaling, has none: they start afresh)."""
    state = checkpoint_run(checkpoint).get(REWARD_SCALE)
    if state is not None and "count" in state:
        set_runners_reward_scale(algo, state)


def check_stages(stages: dict | None, config: Any) -> None:
    """ValueError unless every stage of `stages` (StageSchedule's arguments) is one the task
    of `config`'s EnvRunners takes: the schedule's own check (`begin`, on a throwaway Task),
    run before Ray starts."""
    if stages is not None:
        from agents.sb3.curriculum import StageSchedule

        StageSchedule(**stages).begin(_reference_task(config), 0)


def _reference_task(config: Any) -> Any:
    """A Task built here with the EnvRunners' env_config (one pan): the stages are checked
    and completed against it (`RunnerTasks`)."""
    from granular_env import PanVectorEnv

    return PanVectorEnv(1, task=_task_name(config), **_env_options(config)).task


def _env_options(config: Any) -> dict:
    """The EnvRunners' env options (env_config less its pan count and reward scaling): what
    the driver's own envs (the reference task, the evaluation, the video) are built with."""
    return {key: value for key, value in dict(config.env_config).items() if key not in ("num_envs", NORMALIZE_REWARD)}


def _ended(rows: list) -> list:
    """The rows of iterations in which some episode ended (a mean return to plot)."""
    return [r for r in rows if np.isfinite(r[1])]


def _write_run(
    run_dir: Path,
    task: str,
    rows: list,
    policy: Any,
    evaluation_of: dict,
    video_of: dict | None,
    run: str,
    timing: tuple[float, int],
    runners: list[dict],
) -> None:
    """eval.md (with `evaluation_of`'s episodes, in the envs its other keys build: the
    EnvRunners' action_mode and options), learning_curve.png, the video (`video_of`:
    record_video's seed, format and env options) and train.txt (`_run` has written
    curve.csv); `timing`: (the seconds this run trained, the env steps it began at)."""
    from agents.sb3 import EVALUATION_SEED, curve_notes, evaluate, markdown_table, plot_learning_curve
    from agents.video import record_video

    steps = rows[-1][0]
    ended = _ended(rows)  # curve.csv: written by _run after every iteration
    eval_rows = []
    if evaluation_of["episodes"]:
        result = evaluate(policy, task, seed=EVALUATION_SEED, **evaluation_of)
        (run_dir / "eval.md").write_text(markdown_table({"rllib ppo": result}, task) + "\n")
        eval_rows.append((steps, result["mean_return"], result["success_rate"], result["episodes"]))
    plotted = plot_learning_curve(ended, run_dir / "learning_curve.png", f"RLlib PPO on {ENV_IDS[task]}", eval_rows)
    if video_of is not None:
        record_video(policy, task, run_dir / "eval", **video_of)
    nodes = sorted({r["node_id"] for r in runners})
    with open(run_dir / "train.txt", "w") as f:
        elapsed, begun = timing
        speed = (steps - begun) / max(elapsed, 1e-9)
        f.write(f"{run} seconds={elapsed:.1f} steps_per_s={speed:.0f} nodes={len(nodes)}\n")
        f.write(curve_notes(eval_rows, plotted, steps))
        for r in runners:
            f.write(
                f"env_runner node={r['node_id'][:12]} env={r['env_class']} pans={r['num_envs']} "
                f"batched_steps={r['batched_steps']} env_steps_sampled={r['env_steps_sampled']}\n"
            )
