"""COPL's central experiment on ViZDoom: does the focal reward make PPO learn faster?

python -m bench.learning --quick                       # smoke test: a few hundred steps per run
python -m bench.learning --checkpoint demo:vizdoom     # the bench (docs/bench/learning.json)

Three arms, the same seeds, the same env-step budget and the same policy input:

* ``extrinsic``: the task's own reward only;
* ``model``: plus ``coef ×`` the focal reward of the served model's map, through the running
  service (:class:`~reward_service.testing.ServerProcess` on 127.0.0.1) and the project's own
  :class:`reward_client.sb3.FocalRewardVecEnv`: the real HTTP path;
* ``truth``: plus ``coef ×`` the focal reward of the ground-truth map (the fraction of each patch
  on the target, from ViZDoom's labels buffer) with the SAME kernel, binarisation, delta and
  coefficient: the upper bound of what a perfect map gives.

Every arm runs the same env (labels buffer on, so the game does the same work); the policy sees
only the frame, grayscaled and downsized, never the map, so the arms differ in their reward alone.
Episode returns are the extrinsic ones (recorded below every reward wrapper), in the task's units.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper, VecMonitor

from reward_client._focal import IntrinsicReward
from reward_service.labelled.episodes import patch_fractions
from reward_service.labelled.words import load_words
from reward_service.rewards.focal import focal_kernel, focal_rewards

ARMS = ("extrinsic", "model", "truth")
RESULTS = Path(__file__).parent / "results"
TERMINAL = "terminal_observation"  # where SB3 keeps a finished episode's last observation
POLICY_SHAPE = (60, 80)  # the policy's grayscale frame (H, W): every 4th pixel of 240×320


@dataclass(frozen=True)
class Task:
    """A ViZDoom task and the object whose centring the focal reward asks for."""

    env_id: str
    target: str  # the word sent to the service; its ViZDoom classes come from the word table
    threshold: float  # the extrinsic episode return that counts as learned
    frame_skip: int = 4


TASKS = {
    "basic": Task("VizdoomBasic-v1", "cacodemon", threshold=0.0),
    "health": Task("VizdoomHealthGathering-v1", "medkit", threshold=500.0),
}


class LabelledDoom(gym.Wrapper):
    """ViZDoom with the target's ground-truth patch map beside the frame.

    Observation: ``{"screen": uint8 [240, 320, 3], "truth": float32 [rows, cols]}``, ``truth``
    being the fraction of each patch on the target (zeros on the terminal state, which has no
    buffers).
    """

    def __init__(self, task: Task, grid: tuple[int, int]) -> None:
        import vizdoom.gymnasium_wrapper  # noqa: F401  (registers the Vizdoom*-v1 envs)

        env = gym.make(task.env_id, frame_skip=task.frame_skip, labels_buffer_enabled=True)
        super().__init__(env)
        self.classes, self.grid = set(load_words().classes_for(task.target)), grid
        screen = env.observation_space["screen"]
        self.observation_space = spaces.Dict(
            {"screen": screen, "truth": spaces.Box(0.0, 1.0, grid, np.float32)}
        )

    def _observe(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        state = self.env.unwrapped.state
        truth = np.zeros(self.grid, np.float32)
        if state is not None and state.labels_buffer is not None:
            values = [label.value for label in state.labels if label.object_name in self.classes]
            if values:
                truth = patch_fractions(np.isin(state.labels_buffer, values), self.grid)
        return {"screen": obs["screen"], "truth": truth}

    def reset(self, **kwargs: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        return self._observe(obs), info

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._observe(obs), float(reward), terminated, truncated, info


class TruthFocalVecEnv(VecEnvWrapper):
    """Arm ``truth``: ``extrinsic_coef · r + coef · focal(ground-truth map of the source state)``.

    The same reward as :class:`reward_client.sb3.FocalRewardVecEnv` (the source state's focal
    reward, its delta logic reused) with the labels' map in place of the service's.
    """

    def __init__(
        self,
        venv: VecEnv,
        *,
        coef: float,
        extrinsic_coef: float,
        kernel: str,
        binarize: float | None,
        delta: bool,
    ) -> None:
        super().__init__(venv)
        self.coef, self.extrinsic_coef, self.binarize = coef, extrinsic_coef, binarize
        self.kernel = focal_kernel(kernel, venv.observation_space["truth"].shape)
        self.state = IntrinsicReward(venv.num_envs, delta)
        self._source = np.zeros(venv.num_envs, np.float32)
        self._episode_start = np.ones(venv.num_envs, bool)

    def focal(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """float32 [N] focal rewards of the ground-truth maps ``obs["truth"]`` [N, rows, cols]."""
        return focal_rewards(obs["truth"], self.kernel, binarize=self.binarize)

    def reset(self) -> Any:
        obs = self.venv.reset()
        self._source = self.focal(obs)
        self._episode_start[:] = True
        return obs

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        self.state.start(self._source, False, self._episode_start)
        intrinsic = self.state.step(self._source, False)
        self._episode_start = np.asarray(dones, bool).copy()
        self._source = self.focal(obs)  # after autoreset: the next episode's first frames
        total = self.extrinsic_coef * np.asarray(rewards, np.float32) + self.coef * intrinsic
        for i, info in enumerate(infos):
            info["intrinsic_reward"] = float(intrinsic[i])
        return obs, total.astype(np.float32), dones, infos


class TruthProbe(VecEnvWrapper):
    """Model arm only, changes nothing: puts the ground-truth focal reward of each step's source
    state beside the served one in ``info`` (``truth_focal``, ``focal_reward``), so the bench
    reports how well the served reward tracks the truth on the frames the agent saw."""

    def __init__(self, venv: VecEnv, truth: TruthFocalVecEnv) -> None:
        super().__init__(venv)
        self.truth = truth
        self._source = np.zeros(venv.num_envs, np.float32)

    def reset(self) -> Any:
        obs = self.venv.reset()
        self._source = self.truth.focal(obs)
        return obs

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        for i, info in enumerate(infos):
            info["truth_focal"] = float(self._source[i])
        self._source = self.truth.focal(obs)
        return obs, rewards, dones, infos


class PolicyView(VecEnvWrapper):
    """What PPO sees in every arm: the frame subsampled to 60×80 and grayscaled (uint8 [60, 80, 1]),
    no map; rewards times ``reward_scale``."""

    def __init__(self, venv: VecEnv, reward_scale: float) -> None:
        space = spaces.Box(0, 255, (*POLICY_SHAPE, 1), np.uint8)
        super().__init__(venv, observation_space=space)
        self.reward_scale = reward_scale

    @staticmethod
    def view(obs: dict[str, np.ndarray]) -> np.ndarray:
        screen = obs["screen"]  # uint8 [N, 240, 320, 3]
        step_y, step_x = screen.shape[1] // POLICY_SHAPE[0], screen.shape[2] // POLICY_SHAPE[1]
        small = screen[:, ::step_y, ::step_x].astype(np.float32)  # [N, 60, 80, 3]
        gray = small @ np.array([0.299, 0.587, 0.114], np.float32)  # [N, 60, 80]
        return np.rint(gray).astype(np.uint8)[..., None]  # [N, 60, 80, 1]

    def reset(self) -> np.ndarray:
        return self.view(self.venv.reset())

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        for info in infos:  # PPO bootstraps from it on truncation
            if TERMINAL in info:
                info[TERMINAL] = self.view({k: v[None] for k, v in info[TERMINAL].items()})[0]
        return self.view(obs), rewards * self.reward_scale, dones, infos


class EpisodeLog(BaseCallback):
    """Collects (env steps so far, extrinsic return) per finished episode; prints progress."""

    def __init__(self, label: str, budget: int) -> None:
        super().__init__()
        self.label, self.budget = label, budget
        self.episodes: list[tuple[int, float]] = []
        self.intrinsic: list[float] = []  # per env step: the focal term before coef (0 if none)
        self.served = 0  # env steps whose focal reward the service answered (model arm)
        self.pairs: list[tuple[float, float]] = []  # (served, ground-truth) focal (model arm)
        self.started = time.perf_counter()
        self._next_print = 0

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            self.intrinsic.append(float(info.get("intrinsic_reward", 0.0)))
            self.served += "focal_reward" in info and not info["reward_missing"]
            if "truth_focal" in info:
                self.pairs.append((info["focal_reward"], info["truth_focal"]))
            if "episode" in info:
                self.episodes.append((int(self.num_timesteps), float(info["episode"]["r"])))
        if self.num_timesteps >= self._next_print:
            self._next_print += max(1, self.budget // 5)
            recent = [r for _, r in self.episodes[-20:]]
            mean = f"{np.mean(recent):7.1f}" if recent else "    n/a"
            elapsed = time.perf_counter() - self.started
            print(
                f"  {self.label}: {self.num_timesteps:>7}/{self.budget} steps, "
                f"return (last 20) {mean}, {self.num_timesteps / max(elapsed, 1e-9):.0f} steps/s",
                flush=True,
            )
        return True


@dataclass(frozen=True)
class Settings:
    """One bench's settings, recorded in its results."""

    task: str
    steps: int
    seeds: tuple[int, ...]
    arms: tuple[str, ...]
    coef: float
    extrinsic_coef: float
    reward_scale: float
    kernel: str
    binarize: float | None
    argmax_mask: bool
    delta: bool
    n_envs: int
    n_steps: int  # PPO's rollout per env
    backend: str
    checkpoint: str
    input_size: str
    bins: int


def make_venv(task: Task, grid: tuple[int, int], n_envs: int, seed: int) -> VecEnv:
    venv = DummyVecEnv([lambda: LabelledDoom(task, grid) for _ in range(n_envs)])
    venv.seed(seed)  # sub-env i gets seed + i
    return VecMonitor(venv)  # below every reward wrapper: its returns are the extrinsic ones


def truth_focal(venv: VecEnv, settings: Settings) -> TruthFocalVecEnv:
    return TruthFocalVecEnv(
        venv,
        coef=settings.coef,
        extrinsic_coef=settings.extrinsic_coef,
        kernel=settings.kernel,
        binarize=settings.binarize,
        delta=settings.delta,
    )


def wrap_arm(venv: VecEnv, arm: str, settings: Settings, task: Task, url: str | None) -> VecEnv:
    """The arm's reward on top of the labelled env, then the policy's view (the same for all)."""
    if arm == "model":
        from reward_client.sb3 import FocalRewardVecEnv

        assert url is not None
        venv = FocalRewardVecEnv(
            venv,
            url,
            target=task.target,
            coef=settings.coef,
            extrinsic_coef=settings.extrinsic_coef,
            delta=settings.delta,
            add_map_to_obs=False,
            frame_key="screen",
            kernel=settings.kernel,
            binarize=settings.binarize,
            argmax_mask=settings.argmax_mask,
        )
        venv = TruthProbe(venv, truth_focal(venv, settings))
    elif arm == "truth":
        venv = truth_focal(venv, settings)
    elif arm != "extrinsic":
        raise ValueError(f"unknown arm {arm!r}; expected one of {', '.join(ARMS)}")
    return PolicyView(venv, settings.reward_scale)


PPO_SETTINGS: dict[str, Any] = {
    "n_steps": 32,  # × n_envs (8) = 256 env steps per update
    "batch_size": 64,
    "n_epochs": 10,
    "learning_rate": 1e-3,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "ent_coef": 0.01,
    "clip_range": 0.2,
}
"""PPO's settings, the same in every arm (the rest are Stable-Baselines3's defaults)."""


def small_cnn() -> type:
    """A two-layer CNN (NatureCNN's first two convolutions at half width, 128 features): on 2
    shared cores NatureCNN's update took most of a step's time."""
    import torch
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    class SmallCNN(BaseFeaturesExtractor):
        def __init__(self, observation_space: spaces.Box, features_dim: int = 128) -> None:
            super().__init__(observation_space, features_dim)
            channels, height, width = observation_space.shape  # [1, 60, 80] (transposed)
            self.cnn = torch.nn.Sequential(
                torch.nn.Conv2d(channels, 16, 8, stride=4),
                torch.nn.ReLU(),
                torch.nn.Conv2d(16, 32, 4, stride=2),
                torch.nn.ReLU(),
                torch.nn.Flatten(),
            )
            with torch.no_grad():
                flat = self.cnn(torch.zeros(1, channels, height, width)).shape[1]
            self.linear = torch.nn.Sequential(torch.nn.Linear(flat, features_dim), torch.nn.ReLU())

        def forward(self, observations: torch.Tensor) -> torch.Tensor:
            return self.linear(self.cnn(observations))

    return SmallCNN


def train(
    arm: str, seed: int, settings: Settings, grid: tuple[int, int], url: str | None
) -> dict[str, Any]:
    """One PPO run; its episodes and env-steps/s."""
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    task = TASKS[settings.task]
    venv = wrap_arm(make_venv(task, grid, settings.n_envs, seed), arm, settings, task, url)
    log = EpisodeLog(f"{arm} seed {seed}", settings.steps)
    model = PPO(
        "CnnPolicy",
        venv,
        policy_kwargs={"features_extractor_class": small_cnn(), "normalize_images": True},
        **{
            **PPO_SETTINGS,
            "n_steps": settings.n_steps,
            "batch_size": min(PPO_SETTINGS["batch_size"], settings.n_steps * settings.n_envs),
        },
        seed=seed,
        device="cpu",
        verbose=0,
    )
    started = time.perf_counter()
    model.learn(settings.steps, callback=log)
    wall_s = time.perf_counter() - started
    venv.close()
    return {
        "arm": arm,
        "seed": seed,
        "steps": int(model.num_timesteps),
        "wall_s": wall_s,
        "steps_per_s": model.num_timesteps / wall_s,
        "intrinsic_mean": float(np.mean(log.intrinsic)),
        "intrinsic_nonzero": float(np.mean(np.asarray(log.intrinsic) != 0.0)),
        "served_steps": log.served,
        "served_vs_truth": agreement(log.pairs),
        "episodes": log.episodes,
    }


def ranks(values: np.ndarray) -> np.ndarray:
    """Ranks from 1, ties given their mean rank (binarised maps give many equal rewards)."""
    _, inverse, counts = np.unique(values, return_inverse=True, return_counts=True)
    return (np.cumsum(counts) - (counts - 1) / 2)[inverse]


def agreement(pairs: list[tuple[float, float]]) -> dict[str, float] | None:
    """Spearman's ρ between the served and the ground-truth focal rewards of the same frames,
    and the served reward's mean where the truth is 0 and where it is not (``None``: no pairs)."""
    if len(pairs) < 2:
        return None
    served, truth = np.array(pairs, np.float64).T
    rho = np.corrcoef(ranks(served), ranks(truth))[0, 1] if served.std() and truth.std() else np.nan
    on, off = served[truth > 0], served[truth == 0]
    return {
        "spearman": float(rho),
        "served_mean_where_truth_positive": float(on.mean()) if on.size else float("nan"),
        "served_mean_where_truth_zero": float(off.mean()) if off.size else float("nan"),
        "truth_positive_share": float(on.size / served.size),
    }


def binned(episodes: list[tuple[int, float]], steps: int, bins: int) -> list[float | None]:
    """Mean extrinsic return of the episodes ending in each of ``bins`` equal env-step bins."""
    edges = np.linspace(0, steps, bins + 1)
    out: list[float | None] = []
    for low, high in itertools.pairwise(edges):
        returns = [r for step, r in episodes if low < step <= high]
        out.append(float(np.mean(returns)) if returns else None)
    return out


def steps_to(episodes: list[tuple[int, float]], threshold: float, window: int) -> int | None:
    """The env step at which the mean return of the last ``window`` episodes first reaches
    ``threshold`` (``None``: never)."""
    returns = np.array([r for _, r in episodes])
    for k in range(window, len(episodes) + 1):
        if returns[k - window : k].mean() >= threshold:
            return episodes[k - 1][0]
    return None


def mean_sd(values: list[float]) -> dict[str, float] | None:
    return {"mean": float(np.mean(values)), "sd": float(np.std(values))} if values else None


def summarise(runs: list[dict[str, Any]], settings: Settings, window: int) -> dict[str, Any]:
    """Per arm: return curves (mean ± sd over seeds per bin), steps to threshold, steps/s."""
    task = TASKS[settings.task]
    arms: dict[str, Any] = {}
    for arm in settings.arms:
        mine = [run for run in runs if run["arm"] == arm]
        curves = np.array(
            [binned(r["episodes"], settings.steps, settings.bins) for r in mine], dtype=float
        )  # [seeds, bins], NaN where a bin had no episode end
        reached = [steps_to(r["episodes"], task.threshold, window) for r in mine]
        last = [np.mean([x for _, x in r["episodes"][-window:]]) for r in mine if r["episodes"]]
        arms[arm] = {
            "seeds": [r["seed"] for r in mine],
            "return_mean": np.nanmean(curves, axis=0).tolist(),
            "return_sd": np.nanstd(curves, axis=0).tolist(),
            "final_return": mean_sd([float(x) for x in last]),
            "steps_to_threshold": mean_sd([float(s) for s in reached if s is not None]),
            "reached": f"{sum(s is not None for s in reached)}/{len(reached)}",
            "steps_per_s": mean_sd([r["steps_per_s"] for r in mine]),
        }
    edges = np.linspace(0, settings.steps, settings.bins + 1)
    return {
        "bin_centres": ((edges[:-1] + edges[1:]) / 2).tolist(),
        "threshold": task.threshold,
        "window": window,
        "arms": arms,
    }


def mean_text(stat: dict[str, float] | None, digits: int = 0) -> str:
    return "n/a" if stat is None else f"{stat['mean']:.{digits}f}"


def outcome(summary: dict[str, Any]) -> str:
    """One sentence per focal arm against extrinsic-only: faster to the threshold, and a higher
    final return, each beyond the seeds' spread (the larger of the two sds) or not."""
    arms = summary["arms"]
    if "extrinsic" not in arms:
        return "No extrinsic-only arm ran: nothing to compare with."
    base = arms["extrinsic"]

    def versus(mine: dict | None, theirs: dict | None, lower_is_better: bool, words: str) -> str:
        if mine is None or theirs is None:
            return "not comparable"
        gap = mine["mean"] - theirs["mean"]
        gap = -gap if lower_is_better else gap
        spread = max(mine["sd"], theirs["sd"])
        better, worse = words.split("/")
        beyond = "beyond the seeds' spread"
        return (
            f"{better} {beyond}"
            if gap > spread
            else f"{worse} {beyond}"
            if -gap > spread
            else ("within the seeds' spread")
        )

    sentences = []
    for arm in ("model", "truth"):
        if arm not in arms:
            continue
        row = arms[arm]
        faster = versus(
            row["steps_to_threshold"], base["steps_to_threshold"], True, "faster/slower"
        )
        final = versus(row["final_return"], base["final_return"], False, "higher/lower")
        steps, base_steps = (
            mean_text(row["steps_to_threshold"]),
            mean_text(base["steps_to_threshold"]),
        )
        sentences.append(
            f"**{arm}** against extrinsic-only: reached the threshold in {row['reached']} seeds "
            f"(extrinsic-only {base['reached']}) after {steps} vs {base_steps} env steps on "
            f"average ({faster}); final return {mean_text(row['final_return'], 1)} vs "
            f"{mean_text(base['final_return'], 1)} ({final})."
        )
    return " ".join(sentences)


def plot(report: dict[str, Any], path: Path) -> None:
    try:
        import matplotlib
    except ImportError:  # the bench extra; the JSON holds every figure the plot shows
        print(f"matplotlib not installed (pip install -e '.[bench]'): no {path.name}")
        return

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    summary, settings = report["summary"], report["settings"]
    x = np.array(summary["bin_centres"])
    fig, ax = plt.subplots(figsize=(7, 4))
    for arm, row in summary["arms"].items():
        mean, sd = np.array(row["return_mean"], float), np.array(row["return_sd"], float)
        synthetic = arm == "model" and report["model"]["synthetic"]
        label = LABELS[arm] + (" (synthetic)" if synthetic else "")
        seeds = len(row["seeds"])
        ax.plot(x, mean, label=f"{arm}: {label}, {seeds} seed{'s' * (seeds != 1)}")
        ax.fill_between(x, mean - sd, mean + sd, alpha=0.2)
    ax.axhline(summary["threshold"], color="gray", linestyle=":", label="threshold")
    ax.set_xlabel("env steps")
    ax.set_ylabel("extrinsic episode return")
    ax.set_title(f"PPO on {TASKS[settings['task']].env_id}, mean ± sd over each arm's seeds")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


LABELS = {
    "extrinsic": "task reward only",
    "model": "+ focal of the served model",
    "truth": "+ focal of the ground-truth mask",
}


def serve(settings: Settings, cache_dir: Path) -> Any:
    """The service on 127.0.0.1 with the bench's model (started; stop it when done)."""
    from reward_service.testing import ServerProcess

    args = ("--backend", settings.backend, "--checkpoint", settings.checkpoint)
    # one torch thread: on 2 shared cores a second OpenMP thread spins and made requests 6× slower
    args += ("--torch-threads", "1")
    if settings.input_size:  # a demo checkpoint knows its own
        args += ("--input-size", settings.input_size)
    # preset "attn" is the default, which an openclip backend accepts
    return ServerProcess(cache_dir, args=args, preset="attn").start(timeout_s=300)


def served_grid(url: str) -> tuple[tuple[int, int], dict[str, Any]]:
    import httpx

    model = httpx.get(f"{url}/v1/model", timeout=60).json()
    return (int(model["grid"][0]), int(model["grid"][1])), model


def parse_args(argv: list[str] | None) -> tuple[argparse.Namespace, Settings]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", choices=sorted(TASKS), default="basic")
    parser.add_argument("--steps", type=int, default=6144, help="env steps per run")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--arms", nargs="+", choices=ARMS, default=list(ARMS))
    parser.add_argument("--coef", type=float, default=100.0, help="focal coefficient λ")
    parser.add_argument("--extrinsic-coef", type=float, default=1.0)
    parser.add_argument("--reward-scale", type=float, default=0.01, help="every arm's reward ×")
    parser.add_argument("--kernel", default="gaussian")
    parser.add_argument("--binarize", type=float, default=0.2, help="0 disables")
    parser.add_argument("--no-argmax", action="store_true", help="model arm: no argmax mask")
    parser.add_argument("--delta", action="store_true", help="reward the focal's change")
    parser.add_argument("--n-envs", type=int, default=8)
    parser.add_argument("--backend", default="openclip:reward-service-tiny-vit")
    parser.add_argument("--checkpoint", default="synthetic:0")
    parser.add_argument("--input-size", default=None, help="default: 240x320, a demo's own")
    parser.add_argument("--bins", type=int, default=12)
    parser.add_argument("--window", type=int, default=20, help="episodes in the threshold mean")
    parser.add_argument("--jobs", type=int, default=1, help="runs at once (processes)")
    parser.add_argument("--quick", action="store_true", help="smoke test: 1 seed, 16 steps")
    parser.add_argument("--out", type=Path, default=RESULTS / "learning.json")
    parser.add_argument("--note", action="append", default=[], help="a line for the README")
    parser.add_argument(
        "--combine", type=Path, nargs="+", help="merge these runs' reports into --out, run nothing"
    )
    args = parser.parse_args(argv)
    if args.input_size is None:
        args.input_size = "" if args.checkpoint.startswith("demo:") else "240x320"
    if args.quick:  # one PPO update per run, on 2 envs: the plumbing, not the learning
        args.steps, args.seeds, args.n_envs, args.bins, args.window = 16, [0], 2, 2, 1
    settings = Settings(
        task=args.task,
        steps=args.steps,
        seeds=tuple(args.seeds),
        arms=tuple(args.arms),
        coef=args.coef,
        extrinsic_coef=args.extrinsic_coef,
        reward_scale=args.reward_scale,
        kernel=args.kernel,
        binarize=args.binarize or None,
        argmax_mask=not args.no_argmax,
        delta=args.delta,
        n_envs=args.n_envs,
        n_steps=8 if args.quick else PPO_SETTINGS["n_steps"],
        backend=args.backend,
        checkpoint=args.checkpoint,
        input_size=args.input_size,
        bins=args.bins,
    )
    return args, settings


def combine(paths: list[Path]) -> tuple[Settings, list[dict[str, Any]], dict[str, Any], int]:
    """One bench from runs of its arms made separately (the model arm once its checkpoint
    existed): the settings must agree but for the arms, the seeds (each arm's are recorded in
    its summary) and the model's where it did not run."""
    reports = [json.loads(path.read_text()) for path in paths]
    model_keys = ("backend", "checkpoint", "input_size")
    with_model = [r for r in reports if "model" in r["settings"]["arms"]] or reports[:1]
    first = with_model[0]
    for report in reports:
        for key, value in report["settings"].items():
            if key not in ("arms", "seeds", *model_keys) and value != first["settings"][key]:
                raise SystemExit(f"cannot combine: {key} is {value}, not {first['settings'][key]}")
    arms = [a for a in ARMS if any(a in r["settings"]["arms"] for r in reports)]
    seeds = sorted({seed for report in reports for seed in report["settings"]["seeds"]})
    fields = {**first["settings"], "arms": tuple(arms), "seeds": tuple(seeds)}
    runs = [run for report in reports for run in report["runs"]]
    return Settings(**fields), runs, first["model"], max(r["jobs"] for r in reports)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args, settings = parse_args(argv)
    if args.combine:
        settings, runs, model, args.jobs = combine(args.combine)
        return write(args, settings, runs, model)
    plan = [(arm, seed) for seed in settings.seeds for arm in settings.arms]
    with tempfile.TemporaryDirectory(prefix="bench-learning-") as tmp:
        server = serve(settings, Path(tmp))
        try:
            grid, model = served_grid(server.url)
            print(
                f"{len(plan)} runs of {settings.steps} env steps on {settings.task}, "
                f"grid {grid[0]}x{grid[1]}, {model['name']} {settings.checkpoint}"
                f"{' (SYNTHETIC weights: noise)' if model.get('synthetic') else ''}",
                flush=True,
            )
            if args.jobs > 1:
                import multiprocessing
                from concurrent.futures import ProcessPoolExecutor

                context = multiprocessing.get_context("spawn")
                with ProcessPoolExecutor(args.jobs, mp_context=context) as pool:
                    futures = [
                        pool.submit(train, arm, seed, settings, grid, server.url)
                        for arm, seed in plan
                    ]
                    runs = [future.result() for future in futures]
            else:
                runs = [train(arm, seed, settings, grid, server.url) for arm, seed in plan]
        finally:
            server.stop()
    return write(args, settings, runs, model)


def write(
    args: argparse.Namespace, settings: Settings, runs: list[dict[str, Any]], model: dict
) -> dict[str, Any]:
    """The report: settings, summary, outcome, every run; JSON and the plot beside it."""
    task = TASKS[settings.task]
    summary = summarise(runs, settings, args.window)
    report = {
        "env_id": task.env_id,
        "target": task.target,
        "frame_skip": task.frame_skip,
        "settings": asdict(settings),
        "ppo": PPO_SETTINGS,
        "policy_input": f"grayscale {POLICY_SHAPE[0]}x{POLICY_SHAPE[1]} (no map)",
        "model": {k: model.get(k) for k in ("name", "synthetic", "grid", "input_size")},
        "jobs": args.jobs,
        "summary": summary,
        "outcome": outcome(summary),
        "notes": args.note,
        "runs": runs,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    plot(report, args.out.with_suffix(".png"))
    for arm, row in report["summary"]["arms"].items():
        print(f"{arm}: {row}", flush=True)
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}", flush=True)
    return report


if __name__ == "__main__":
    main(sys.argv[1:])
