"""agents/hyperparameters.toml: the per-task training hyperparameters and how they are read."""

import pytest

pytest.importorskip("stable_baselines3")

from agents.sb3 import hyperparameters as hp  # noqa: E402
from granular_env.tasks import DEFAULT_GAMMA  # noqa: E402


def test_ppo_defaults_for_gather():
    assert hp.default_hyperparameters("ppo", 32, "gather") == {
        "n_steps": 32,
        "batch_size": 256,
        "n_epochs": 5,
        "learning_rate": 3e-4,
        "gamma": DEFAULT_GAMMA,
        "gae_lambda": 0.95,
        "ent_coef": 0.0,
        "clip_range": 0.2,
    }


@pytest.mark.parametrize(("num_envs", "n_steps"), [(1, 1024), (16, 64), (32, 32), (100, 16), (256, 16)])
def test_ppo_rollout_size_follows_num_envs(num_envs, n_steps):
    assert hp.default_hyperparameters("ppo", num_envs)["n_steps"] == n_steps


def test_task_table_overrides_the_algorithm_table(monkeypatch):
    table = {"ppo": {"rollout_samples": 2048, "n_epochs": 5, "toss": {"n_epochs": 10, "ent_coef": 0.01}}}
    monkeypatch.setattr(hp, "_table", lambda: table)
    assert hp.default_hyperparameters("ppo", 16, "toss") == {
        "n_epochs": 10,
        "ent_coef": 0.01,
        "gamma": DEFAULT_GAMMA,
        "n_steps": 128,
    }
    assert hp.default_hyperparameters("ppo", 16, "gather")["n_epochs"] == 5
    assert hp.params_gamma("ppo", 16, {"gamma": 0.9}, "toss") == 0.9


def test_every_task_has_a_table_and_bad_names_are_refused():
    import granular_env

    for algo in ("ppo", "sac"):
        for task in granular_env.ENV_IDS:
            gamma = 0.995 if (algo, task) == ("ppo", "serve") else DEFAULT_GAMMA  # Serve: a longer horizon
            assert hp.default_hyperparameters(algo, 8, task)["gamma"] == gamma
    with pytest.raises(ValueError, match="algo must be one of"):
        hp.default_hyperparameters("a2c", 8)
    with pytest.raises(ValueError, match="task must be one of"):
        hp.default_hyperparameters("ppo", 8, "fry")


def test_a_linear_schedule_decays_to_zero_and_a_bad_one_names_the_key():
    rate = hp.default_hyperparameters("ppo", 32, "serve")["learning_rate"]
    assert (rate(1.0), rate(0.5), rate(0.0)) == (3e-4, 1.5e-4, 0.0)  # SB3's progress_remaining, 1 -> 0
    for bad in ("lin_x", "exp_1e-3", "lin_-1", "lin_inf"):
        message = f"learning_rate must be a number or 'lin_<start>' with a finite start > 0, got '{bad}'"
        with pytest.raises(ValueError, match=message):
            hp._schedule("learning_rate", bad)


def test_the_extractor_table_gives_the_linear_grid_layer_and_toss_its_convolutions(monkeypatch):
    assert hp.default_extractor() == {"pool": 2, "channels": ()}
    assert hp.default_extractor("gather") == {"pool": 2, "channels": ()}
    assert hp.default_extractor("toss") == {"pool": 2, "channels": (16, 32)}
    table = {"extractor": {"pool": 2, "channels": [], "spread": {"pool": 3, "grid_features": 32}}}
    monkeypatch.setattr(hp, "_table", lambda: table)
    assert hp.default_extractor("spread") == {"pool": 3, "channels": (), "grid_features": 32}
    with pytest.raises(ValueError, match="task must be one of"):
        hp.default_extractor("fry")
