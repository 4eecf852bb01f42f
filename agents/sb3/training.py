"""Training: `train` runs PPO or SAC on the native vectorised env and writes a run directory
(model, checkpoints, curves, video), with the task's hyperparameters (agents/hyperparameters.toml)."""

from __future__ import annotations

import os
import time
import warnings
from pathlib import Path
from typing import Any

import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

from agents.video import record_video
from granular_env import ENV_IDS
from granular_env.checks import check_int, is_int, keywords_not_taken

from .checks import ALGOS, MAX_SEED, check_task
from .curriculum import CURRICULUM_CSV, SuccessCurriculum, curriculum_arguments, read_curriculum_csv
from .curves import (
    check_callback_counts,
    curve_notes,
    earlier_run_dir,
    made_run_dir,
    make_callbacks,
    plot_learning_curve,
    read_earlier_curves,
    reward_scale_path,
)
from .extractor import policy_kwargs
from .hyperparameters import (
    check_hyperparameter_values,
    constructor_arguments,
    default_extractor,
    default_hyperparameters,
    params_gamma,
    with_shaping_discount,
)
from .model import SB3Policy, record_env_settings, saved_env_settings, saved_model_data
from .vec_env import PanSB3VecEnv
from .warm_start import check_warm_start_options, pretrain_from_policy


def train(
    task: str,
    algo: str = "ppo",
    timesteps: int = 200_000,
    seed: int = 0,
    *,
    num_envs: int = 32,
    device: str = "cpu",
    run_dir: str | Path | None = None,
    resume: str | Path | None = None,
    checkpoint_freq: int = 50_000,
    progress_bar: bool = False,
    tensorboard: bool = True,
    hyperparameters: dict | None = None,
    env_kwargs: dict | None = None,
    video: bool = True,
    warm_start: str | None = None,
    warm_start_kwargs: dict | None = None,
    verbose: int = 0,
    eval_freq: int = 25_000,
    eval_episodes: int = 10,
    video_format: str | None = None,
    curriculum: bool | dict = True,
) -> tuple[Any, Path]:
    """Train `algo` on `task` with the native vectorised env; returns (model, run_dir).

    Writes into run_dir (default runs/<task>-<algo>-<seed>/): model.zip, vecnormalize.pkl (the
    reward scale, also beside each checkpoint), checkpoints/, tb/ (TensorBoard), curve.csv (mean
    return and success rate of the training episodes ended in each rollout), eval_curve.csv
    (`eval_episodes` deterministic episodes every `eval_freq` env steps and at the end; 0
    episodes: none), learning_curve.png (both against env steps; train.txt says why when there
    is nothing to plot), eval.mp4 (or eval.gif with video_format="gif": one seeded episode); the
    CSVs grow as it runs; the zips record the task and action_mode (`record_env_settings`); an earlier
    run's outputs there move aside first (`made_run_dir`). `resume` continues a saved model zip of `task` in
    its action_mode (`_check_resume`): its reward scale, and its run's curves and curriculum stage up to its steps.
    `warm_start="heuristic"` (PPO, new models only) first clones the task's scripted controller
    into the policy (`pretrain_from_policy`, options in `warm_start_kwargs`) and saves that
    model as checkpoints/model_0_steps.zip before PPO fine-tunes it. `curriculum`: True trains
    through the task's [curriculum.<task>] stages of the file where it has them (Toss, Serve:
    `SuccessCurriculum`, stages reached in curriculum.csv), False never, a dict:
    SuccessCurriculum's arguments. Evaluation scores the task as built."""
    counts = (timesteps, num_envs, checkpoint_freq, eval_freq, eval_episodes)
    _check_train_args(task, algo, seed, counts, hyperparameters, (warm_start, warm_start_kwargs), resume, env_kwargs)
    options = curriculum_arguments(task, curriculum)
    run_dir = _run_folder(run_dir, f"{task}-{algo}-{seed}", resume)
    env_kwargs = with_shaping_discount(env_kwargs or {}, params_gamma(algo, num_envs, hyperparameters, task))
    venv = _make_venv(task, algo, num_envs, seed, hyperparameters, env_kwargs, resume)
    tb = str(run_dir / "tb") if tensorboard else None
    model = _make_model(algo, task, venv, seed, device, tb, verbose, resume, hyperparameters, env_kwargs)
    if warm_start is not None:
        _warm_start(model, task, run_dir, seed, env_kwargs, verbose, warm_start_kwargs)
    callbacks = _callbacks(run_dir, model, resume, options, checkpoint_freq, task, eval_freq, eval_episodes, env_kwargs)
    elapsed = _learn(model, callbacks, int(timesteps), progress_bar, resume is None, f"{task}-{algo}", run_dir)
    _save(model, venv, run_dir / "model.zip")
    run = f"task={task} algo={algo} seed={seed} timesteps={timesteps} num_envs={num_envs}"
    _write_curves(run_dir, callbacks, f"{algo.upper()} on {ENV_IDS[task]}", run, timesteps, elapsed)
    if video:
        record_video(SB3Policy(model), task, run_dir / "eval", seed=seed, format=video_format, **env_kwargs)
    venv.close()
    return model, run_dir


def _check_train_args(
    task: str,
    algo: str,
    seed: Any,
    counts: tuple,
    hyperparameters: dict | None,
    warm: tuple,
    resume: Any,
    env_kwargs: dict | None,
) -> None:
    """Every argument of train() checked before anything is made; `counts`: (timesteps, num_envs,
    checkpoint_freq, eval_freq, eval_episodes); `warm`: (warm_start, warm_start_kwargs)."""
    timesteps, num_envs, checkpoint_freq, eval_freq, eval_episodes = counts
    warm_start, warm_start_kwargs = warm
    check_task(task)
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    check_int("seed", seed, 0, MAX_SEED, note=" (SB3 seeds numpy's legacy generator with it)")
    check_int("timesteps", timesteps, 1)
    check_int("num_envs", num_envs, 1)
    check_hyperparameters(algo, hyperparameters or {}, num_envs)
    check_callback_counts(checkpoint_freq, eval_freq, eval_episodes)
    if warm_start is not None:
        if warm_start != "heuristic":
            raise ValueError(f"warm_start must be None or 'heuristic', got {warm_start!r}")
        if algo != "ppo" or resume is not None:
            raise ValueError("warm_start needs algo='ppo' and no resume")
    if warm_start_kwargs and warm_start is None:
        raise ValueError("warm_start_kwargs need warm_start='heuristic'")
    check_warm_start_options(warm_start_kwargs or {})
    if resume is not None:
        _check_resume(resume, task, env_kwargs or {})


ALGO_CLASSES = {"ppo": PPO, "sac": SAC}  # ALGOS' SB3 classes
# the SB3 constructor's arguments that train() sets itself
SET_BY_TRAIN = frozenset({"self", "policy", "env", "seed", "device", "tensorboard_log", "verbose", "policy_kwargs",
                          "_init_setup_model"})  # fmt: skip


def check_hyperparameters(algo: str, hyperparameters: dict, num_envs: int | None = None) -> None:
    """ValueError naming the `hyperparameters` that are not the SB3 `algo` constructor's own
    (train() sets the policy, env, seed, device, logging and policy_kwargs) nor the file's
    rollout_samples (PPO), and the allowed ones; then their values (`check_hyperparameter_values`),
    and with `num_envs` PPO's rollout: SB3 asserts n_steps x num_envs > 1 where it normalises advantages."""
    cls = ALGO_CLASSES[algo]
    own = {"rollout_samples"} if algo == "ppo" else set()
    unknown, allowed = keywords_not_taken(hyperparameters, cls.__init__, SET_BY_TRAIN, own)
    if unknown:
        raise ValueError(f"hyperparameters {unknown} are not {cls.__name__}'s; allowed: {allowed}")
    check_hyperparameter_values(algo, hyperparameters)
    n_steps = constructor_arguments(hyperparameters, num_envs or 1).get("n_steps") if algo == "ppo" else None
    normalised = hyperparameters.get("normalize_advantage", True)  # SB3 asserts a rollout of 2 only for it
    if num_envs is not None and is_int(n_steps) and n_steps * num_envs < 2 and normalised:
        raise ValueError(f"hyperparameter n_steps x num_envs must be >= 2 (SB3's rollout), got {n_steps} x {num_envs}")


def _run_folder(run_dir: str | Path | None, name: str, resume: str | Path | None) -> Path:
    """`made_run_dir`, a resume's folder checked at the zip's env steps."""
    steps = int(saved_model_data(resume).get("num_timesteps", 0)) if resume is not None else 0
    return made_run_dir(run_dir, name, resume, steps)


def _check_resume(resume: str | Path, task: str, env_kwargs: dict) -> None:
    """A resumed model goes on with the task and in the action_mode its zip records (one saved
    without a record, in those asked for)."""
    recorded = saved_env_settings(resume)
    saved, asked = recorded.get("action_mode"), env_kwargs.get("action_mode", "rates")
    if saved is not None and asked != saved:
        raise ValueError(
            f"env_kwargs action_mode={asked!r} (train.py --action-mode), but the model at {resume} was trained "
            f"with action_mode={saved!r}: resume it with action_mode={saved!r}"
        )
    if recorded.get("task", task) != task:
        raise ValueError(f"resume: the model at {resume} was trained on task {recorded['task']!r}, not {task!r}")


def _make_venv(
    task: str, algo: str, num_envs: int, seed: int, hyperparameters: dict | None, env_kwargs: dict, resume: Any
) -> Any:
    """The training env: PanSB3VecEnv with episode statistics and rewards scaled by a running
    estimate of the return's std (observations are already normalised by the env; the scaling
    does not change the policy, so models load alone), resumed from the model's saved scale."""
    env = VecMonitor(PanSB3VecEnv(task, num_envs=num_envs, seed=seed, **env_kwargs))
    gamma = params_gamma(algo, num_envs, hyperparameters, task)
    venv = VecNormalize(env, norm_obs=False, norm_reward=True, gamma=gamma)
    if resume is not None:
        _restore_reward_scale(venv, resume)
    return venv


def _save(model: Any, venv: Any, path: Path) -> None:
    """The model at `path` and its reward scale beside it (`reward_scale_path`), each written
    beside its place and then renamed onto it: a run killed while saving over the model it was
    resumed from keeps that model whole."""
    for target, write in ((path, model.save), (reward_scale_path(path), venv.save)):
        part = target.with_name(f"{target.stem}.part{target.suffix}")  # SB3 keeps a .zip suffix as given
        write(part)
        os.replace(part, target)


def _restore_reward_scale(venv: Any, resume: str | Path) -> None:
    """Give a resumed run the reward scale (VecNormalize's running return statistics) saved
    with the model it resumes (`reward_scale_path`), so its first rollouts are scaled as the
    saved run's last ones were; a model saved without them (before 2026-12-24) starts a
    fresh estimate, with a warning."""
    path = reward_scale_path(resume)
    if not path.is_file():
        warnings.warn(f"resume: no reward scale at {path}; the running return estimate starts afresh", stacklevel=3)
        return
    saved = VecNormalize.load(str(path), venv.venv)
    venv.ret_rms = saved.ret_rms


def _make_model(
    algo: str,
    task: str,
    venv: Any,
    seed: int,
    device: str,
    tensorboard_log: str | None,
    verbose: int,
    resume: str | Path | None,
    hyperparameters: dict | None,
    env_kwargs: dict,
) -> Any:
    """A new PPO or SAC model on `venv` (the grid+state extractor, as the file sets it for `task`),
    or the one saved at `resume`, with the task and `env_kwargs`' action_mode recorded on it."""
    # One torch thread: on a shared 2-core machine a second one made a CNN update ~17x slower
    # (threads contend with the simulator's numba threads and other processes).
    torch.set_num_threads(1)
    cls = ALGO_CLASSES[algo]
    if resume is not None:
        model = cls.load(resume, env=venv, device=device, tensorboard_log=tensorboard_log)
        record_env_settings(model, task, env_kwargs)
        return model
    params = default_hyperparameters(algo, venv.num_envs, task)
    params.update(constructor_arguments(hyperparameters or {}, venv.num_envs))
    kwargs = policy_kwargs(log_std_init=-1.0 if algo == "ppo" else None, algo=algo, **default_extractor(task))
    model = cls(
        "MultiInputPolicy",
        venv,
        seed=seed,
        device=device,
        tensorboard_log=tensorboard_log,
        verbose=verbose,
        policy_kwargs=kwargs,
        **params,
    )
    record_env_settings(model, task, env_kwargs)
    return model


def _keep_logs_in(model: Any, run_dir: Path) -> None:
    """Without TensorBoard, SB3's learn() configures a logger with no folder, and SB3 then makes an
    empty tempdir/SB3-<date and time> one for it at every call: the same logger here (the console
    at verbose >= 1, else nothing; no files), given the run's folder."""
    if model.tensorboard_log is None:
        model.set_logger(configure(str(run_dir), ["stdout"] if model.verbose >= 1 else []))


def _warm_start(
    model: Any, task: str, run_dir: Path, seed: int, env_kwargs: dict, verbose: int, warm_start_kwargs: dict | None
) -> None:
    """Clone the task's scripted controller into `model` and save it as checkpoints/model_0_steps.zip."""
    from agents.heuristic import make_heuristic

    start = time.perf_counter()
    teacher = make_heuristic(task)
    options = warm_start_kwargs or {}
    stats = pretrain_from_policy(
        model, teacher, task, seed=seed + 1_000_000, env_kwargs=env_kwargs, verbose=verbose, **options
    )
    (run_dir / "checkpoints").mkdir(exist_ok=True)
    _save(model, model.get_env(), run_dir / "checkpoints" / "model_0_steps.zip")
    mse = [round(m, 5) for m in stats["mse"]]
    seconds = time.perf_counter() - start
    (run_dir / "warm_start.txt").write_text(
        f"teacher=heuristic samples={stats['samples']} mse={mse} seconds={seconds:.1f} kwargs={options}\n"
    )


def _callbacks(
    run_dir: Path,
    model: Any,
    resume: str | Path | None,
    curriculum: dict | None,
    checkpoint_freq: int,
    task: str,
    eval_freq: int,
    eval_episodes: int,
    env_kwargs: dict,
) -> tuple:
    """(curve, checkpoint, evaluation, curriculum) callbacks (`make_callbacks`; the curriculum
    None without one), writing run_dir's CSVs as they grow. A resumed model goes on from the
    rows its run (the zip's folder, or the run's for a checkpoint) wrote up to its steps: the
    curves, and the curriculum at the stage they reached."""
    earlier, steps = (earlier_run_dir(resume) if resume is not None else None), model.num_timesteps
    callbacks = make_callbacks(
        run_dir, checkpoint_freq, model.get_env().num_envs, task, eval_freq, eval_episodes, env_kwargs=env_kwargs,
        earlier=read_earlier_curves(earlier, steps) if earlier is not None else None,
    )  # fmt: skip
    if curriculum is None:
        return (*callbacks, None)
    rows = read_curriculum_csv(earlier / CURRICULUM_CSV, steps) if earlier is not None else []
    return (*callbacks, SuccessCurriculum(**curriculum, path=run_dir / CURRICULUM_CSV, rows=rows))


def _learn(
    model: Any, callbacks: tuple, timesteps: int, progress_bar: bool, reset: bool, name: str, run_dir: Path
) -> float:
    """Run SB3's learn with (curve, checkpoint, evaluation, curriculum) callbacks (None: left
    out), logging into run_dir (`_keep_logs_in`); the seconds it took, less those spent evaluating."""
    _keep_logs_in(model, run_dir)
    start = time.perf_counter()
    model.learn(
        timesteps,
        CallbackList([c for c in callbacks if c is not None]),
        progress_bar=progress_bar,
        reset_num_timesteps=reset,
        tb_log_name=name,
    )
    evaluation = callbacks[2]
    return time.perf_counter() - start - (evaluation.seconds if evaluation is not None else 0.0)


def _write_curves(run_dir: Path, callbacks: tuple, title: str, run: str, timesteps: int, elapsed: float) -> None:
    """learning_curve.png and train.txt (the callbacks have written the CSVs as they went)."""
    curve, _, evaluation, _ = callbacks
    eval_rows = evaluation.rows if evaluation is not None else []
    plotted = plot_learning_curve(curve.rows, run_dir / "learning_curve.png", title, eval_rows)
    extra = f" (evaluation {evaluation.seconds:.1f} s more)" if evaluation is not None else ""
    speed = timesteps / max(elapsed, 1e-9)
    with open(run_dir / "train.txt", "w") as f:
        f.write(f"{run} seconds={elapsed:.1f} steps_per_s={speed:.0f}{extra}\n")
        f.write(curve_notes(eval_rows, plotted, timesteps))
