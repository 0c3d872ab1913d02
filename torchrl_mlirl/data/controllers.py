"""Demonstrators that need no neural network: linear controllers, found without (or with very little) training.

``find_linear_controller`` (random search; the quick start's InvertedPendulum-v5), ``lqr_controller`` (an LQR
gain about the env's zero state, from a finite-difference linearisation of the MuJoCo simulation; e.g.
InvertedDoublePendulum-v5, where random search finds nothing in thousands of candidates) and
``augmented_random_search`` (Mania, Guy, Recht 2018, "Simple random search provides a competitive approach to
reinforcement learning", ARS V2-t: a linear policy on running-normalised observations; for locomotion tasks
such as Swimmer-v5, where it finds a ~355-return gait in a minute of one core). All give numpy
``obs → action`` callables in the ``[-1, 1]`` action space of ``make_gym``, the form the dataset builder and
``ExpertDemos.from_policy`` take.

Example:
    >>> import numpy as np
    >>> from torchrl_mlirl.data.controllers import lqr_controller
    >>> act = lqr_controller("InvertedDoublePendulum-v5")
    >>> act(np.zeros(9, dtype=np.float32)).shape            # [act_dim], in [-1, 1]
    (1,)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

from ..tasks import make_gym

# The state (qpos, qvel) read off each supported env's observation: obs → [nq + nv].
_STATE_FROM_OBS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    # [x, sin θ1, sin θ2, cos θ1, cos θ2, ẋ, θ̇1, θ̇2, constraint force]
    "InvertedDoublePendulum-v5": lambda o: np.concatenate(
        [o[..., :1], np.arctan2(o[..., 1:3], o[..., 3:5]), o[..., 5:8]], -1),
    # [x, θ, ẋ, θ̇]
    "InvertedPendulum-v5": lambda o: o[..., :4],
}


def find_linear_controller(env_id: str, seed: int = 0, candidates: int = 2000, scale: float = 2.0) -> np.ndarray:
    """Random search for a linear policy ``a = clip(K·s, -1, 1)`` that survives 1000 steps on 5 test seeds;
    returns ``K`` ``[1, obs_dim]``."""
    env = make_gym(env_id)
    rng = np.random.default_rng(seed)

    def episode(K, s):
        obs, _ = env.reset(seed=s)
        ret = 0.0
        for _ in range(1000):
            obs, r, term, trunc, _ = env.step(np.clip(K @ obs, -1, 1).astype(np.float32))
            ret += r
            if term or trunc:
                break
        return ret

    dim = env.observation_space.shape[0]
    for i in range(candidates):
        K = rng.normal(size=(1, dim)) * scale
        if episode(K, 500_000 + i) >= 1000 and min(episode(K, 600_000 + j) for j in range(5)) >= 1000:
            return K
    raise RuntimeError(f"no linear controller found for {env_id} in {candidates} candidates")


def linearize(env_id: str, eps: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """``(A [n, n], B [n, m])`` of one env step (``frame_skip`` simulation steps) about the zero state and zero
    control, ``n = nq + nv`` (state ``[qpos, qvel]``), ``m`` = the actuators; central differences."""
    env = make_gym(env_id)
    env.reset(seed=0)
    sim = env.unwrapped
    nq, nv, m = sim.model.nq, sim.model.nv, sim.model.nu

    def step(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        sim.set_state(x[:nq], x[nq:])
        sim.do_simulation(u, sim.frame_skip)
        return np.concatenate([sim.data.qpos, sim.data.qvel])

    x0, u0 = np.zeros(nq + nv), np.zeros(m)
    A = np.stack([(step(x0 + eps * e, u0) - step(x0 - eps * e, u0)) / (2 * eps) for e in np.eye(nq + nv)], 1)
    B = np.stack([(step(x0, u0 + eps * e) - step(x0, u0 - eps * e)) / (2 * eps) for e in np.eye(m)], 1)
    env.close()
    return A, B


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, iters: int = 5000,
             tol: float = 1e-10) -> np.ndarray:
    """The discrete-time LQR gain ``K [m, n]`` (``u = −K x``), from the Riccati recursion run to convergence.

    >>> K = lqr_gain(np.array([[1.0]]), np.array([[1.0]]), np.eye(1), np.eye(1))
    >>> round(float(K[0, 0]), 4)                             # golden ratio − 1
    0.618
    """
    P = Q.copy()
    for _ in range(iters):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P_next = Q + A.T @ P @ (A - B @ K)
        if np.max(np.abs(P_next - P)) < tol * max(1.0, np.max(np.abs(P))):
            return np.linalg.solve(R + B.T @ P_next @ B, B.T @ P_next @ A)
        P = P_next
    raise RuntimeError("the Riccati recursion did not converge: is the system stabilisable?")


def lqr_controller(env_id: str, q_diag: np.ndarray | None = None, r: float = 1.0) -> Callable[[np.ndarray],
                                                                                            np.ndarray]:
    """An LQR demonstrator ``obs → clip(−K·x(obs), −1, 1)`` about the env's zero (upright) state, for the envs
    whose state can be read off the observation (``InvertedPendulum-v5``, ``InvertedDoublePendulum-v5``).
    ``q_diag``: state weights (default: 1 on positions and angles ×10, 1 on velocities); ``r``: control
    weight. Actions are the env's controls, which for these envs are already in ``[-1, 1]`` after
    ``make_gym``'s rescaling of the ctrl range (its scale is folded into the gain)."""
    if env_id not in _STATE_FROM_OBS:
        raise ValueError(f"lqr_controller knows how to read the state off the observation of "
                         f"{sorted(_STATE_FROM_OBS)}, not {env_id!r}")
    A, B = linearize(env_id)
    env = make_gym(env_id)
    sim = env.unwrapped
    nq = sim.model.nq
    lo, hi = sim.model.actuator_ctrlrange.T
    env.close()
    n = A.shape[0]
    q = np.concatenate([np.full(nq, 10.0), np.ones(n - nq)]) if q_diag is None else np.asarray(q_diag, float)
    K = lqr_gain(A, B, np.diag(q), r * np.eye(B.shape[1]))
    mid, half = (hi + lo) / 2, (hi - lo) / 2
    state_of = _STATE_FROM_OBS[env_id]

    def act(obs: np.ndarray) -> np.ndarray:
        ctrl = -K @ state_of(np.asarray(obs, dtype=np.float64))
        return np.clip((ctrl - mid) / half, -1.0, 1.0).astype(np.float32)

    return act


@dataclass(frozen=True)
class LinearPolicy:
    """``obs → clip(M·(obs − mean)/std, −1, 1)``: the policy ``augmented_random_search`` returns.

    >>> pi = LinearPolicy(np.ones((1, 2)), np.zeros(2), np.ones(2))
    >>> pi(np.array([0.3, 2.0], dtype=np.float32))           # [act_dim], clipped into [-1, 1]
    array([1.], dtype=float32)
    """

    M: np.ndarray
    """Gain ``[act_dim, obs_dim]`` on the normalised observation."""
    mean: np.ndarray
    """Observation mean ``[obs_dim]`` (frozen at the end of the search)."""
    std: np.ndarray
    """Observation std ``[obs_dim]`` (frozen at the end of the search)."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((np.asarray(obs, np.float64) - self.mean) / self.std @ self.M.T, -1.0, 1.0).astype(np.float32)


def augmented_random_search(env_id: str, iterations: int = 60, directions: int = 8, top: int = 4,
                            step_size: float = 0.02, noise: float = 0.03, seed: int = 0,
                            horizon: int | None = None, min_std: float = 1e-2,
                            progress: bool = True) -> tuple[LinearPolicy, list[float]]:
    """ARS V2-t (Mania et al. 2018, Algorithm 2): per iteration, ``directions`` Gaussian perturbations ``δ`` of
    the gain ``M``, each rolled out as ``M ± noise·δ`` from one shared env seed; the ``top`` directions by
    ``max(r₊, r₋)`` move ``M`` by ``step_size / (top·σ_r) · Σ (r₊ − r₋) δ`` (``σ_r``: the std of their
    ``2·top`` returns). Observations are normalised by the running mean and std of every state visited so far
    (floored at ``min_std``), which are frozen in the returned policy. Returns ``(policy, curve)``, ``curve`` the
    return of the current policy after each iteration on one fixed evaluation seed. Deterministic given
    ``seed``; ``horizon`` (default: the env's episode limit) caps each rollout.

    >>> pi, curve = augmented_random_search("Swimmer-v5", iterations=2, horizon=50, progress=False)
    >>> pi.M.shape, len(curve)                               # [act_dim, obs_dim], one return per iteration
    ((2, 8), 2)
    """
    if min(iterations, directions, top) < 1 or top > directions:
        raise ValueError(f"augmented_random_search needs iterations, directions >= 1 and 1 <= top <= directions, "
                         f"got iterations={iterations}, directions={directions}, top={top}")
    env = make_gym(env_id)
    horizon = horizon or (env.spec.max_episode_steps if env.spec and env.spec.max_episode_steps else 1000)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    rng = np.random.default_rng(seed)
    count, total, total_sq = 0, np.zeros(obs_dim), np.zeros(obs_dim)

    def rollout(pi: LinearPolicy, env_seed: int, record: bool) -> float:
        nonlocal count, total, total_sq
        obs, _ = env.reset(seed=env_seed)
        ret = 0.0
        for _ in range(horizon):
            if record:
                count, total, total_sq = count + 1, total + obs, total_sq + obs.astype(np.float64) ** 2
            obs, r, term, trunc, _ = env.step(pi(obs))
            ret += float(r)
            if term or trunc:
                break
        return ret

    M, mean, std = np.zeros((act_dim, obs_dim)), np.zeros(obs_dim), np.ones(obs_dim)
    curve = []
    for _ in tqdm(range(iterations), desc=f"ARS {env_id}", disable=not progress):
        deltas = rng.normal(size=(directions, act_dim, obs_dim))
        plus, minus = np.zeros(directions), np.zeros(directions)
        for k in range(directions):
            env_seed = int(rng.integers(2**31))
            plus[k] = rollout(LinearPolicy(M + noise * deltas[k], mean, std), env_seed, True)
            minus[k] = rollout(LinearPolicy(M - noise * deltas[k], mean, std), env_seed, True)
        best = np.argsort(-np.maximum(plus, minus), kind="stable")[:top]
        sigma = np.concatenate([plus[best], minus[best]]).std()
        M = M + step_size / (top * max(sigma, 1e-8)) * np.einsum("k,kij->ij", plus[best] - minus[best], deltas[best])
        mean = total / count
        std = np.sqrt(np.maximum(total_sq / count - mean**2, 0.0)).clip(min_std)
        curve.append(rollout(LinearPolicy(M, mean, std), 2**31 + seed, False))
    env.close()
    return LinearPolicy(M, mean, std), curve
