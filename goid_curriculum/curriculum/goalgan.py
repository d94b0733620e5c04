"""GoalGAN (Florensa et al. 2018, "Automatic goal generation for RL agents"), the paper's baseline.

A least-squares GAN whose discriminator learns the GOID labels (eq. 5 of Florensa et al.):

    min_D  E_data[ y (D(g) - b)^2 + (1 - y) (D(g) - a)^2 ] + E_z[ (D(G(z)) - a)^2 ]
    min_G  E_z[ (D(G(z)) - c)^2 ]        with a = -1, b = 1, c = 0,

y = 1 for GOID goals and 0 for every other labelled goal (easy or hard), so the generator is pushed
towards goals the discriminator calls GOID. Hyperparameters as in the original: noise dimension 4,
generator 2x256 ReLU, discriminator 2x128 leaky ReLU (slope 0.2), RMSProp lr 1e-3, batch 64,
~250 training iterations per curriculum step, samples plus 0.5 m Gaussian noise, clipped.

Training data: the original trains on the current iteration's labelled goals. Here the GAN keeps a
FIFO of the most recent labelled goals (`label_buffer_size`, 300 by default = one iteration's goals),
so an iteration with few labelled goals (training-mode labeling) is topped up with the previous ones.
The generator's tanh output is scaled to the goal-space bounds, and the discriminator sees goals
normalised to [-1, 1]. Sampling noise z and minibatches come from the GAN's own torch.Generator.

Old goals: by default the curriculum's easy buffer serves them. With `replay_distance` > 0 the GAN
keeps the anchor's replay (`StateCollection(distance_threshold=coll_eps)` in maze_gan_algo.py): every
GOID-labelled goal and, with `on_policy_steps`, the states the current policy visits toward uniform
feasible goals each iteration (`add_on_policy`), each kept only if it is farther than the distance
from every state already there (and from the ones before it in its batch); the old goals are drawn
from it uniformly, without replacement while it holds enough.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from goid_curriculum.curriculum.buffers import as_goal_array, pairwise_distances
from goid_curriculum.curriculum.generator_base import GoalGenerator, Metadata, Tensors
from goid_curriculum.curriculum.labels import LABEL_GOID, LABEL_UNLABELED

LSGAN_A, LSGAN_B, LSGAN_C = -1.0, 1.0, 0.0
MAX_REPLAY = 100_000  # replay states kept (the anchor's grows without bound; 0.3 m apart, a maze holds far fewer)
LEAKY_SLOPE = 0.2


def _mlp(
    in_dim: int, hidden: tuple[int, ...], out_dim: int, activation: type[nn.Module], **kwargs: float
) -> nn.Sequential:
    layers: list[nn.Module] = []
    last = in_dim
    for size in hidden:
        layers += [nn.Linear(last, size), activation(**kwargs)]
        last = size
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


class GoalGAN(GoalGenerator):
    """LSGAN goal generator conditioned on GOID labels (see the module docstring)."""

    name = "goalgan"

    def __init__(
        self,
        goal_low: tuple[float, ...],
        goal_high: tuple[float, ...],
        noise_dim: int = 4,
        generator_hidden: tuple[int, ...] = (256, 256),
        discriminator_hidden: tuple[int, ...] = (128, 128),
        learning_rate: float = 1e-3,
        batch_size: int = 64,
        train_iterations: int = 250,
        sample_noise_std: float = 0.5,
        label_buffer_size: int = 300,
        replay_distance: float = 0.0,
        on_policy_steps: int = 0,
        seed: int = 0,
    ):
        super().__init__(goal_low, goal_high)
        if min(noise_dim, batch_size, label_buffer_size) < 1 or train_iterations < 0 or sample_noise_std < 0:
            raise ValueError(
                "GoalGAN needs noise_dim, batch_size, label_buffer_size >= 1, "
                "train_iterations >= 0 and sample_noise_std >= 0"
            )
        self.noise_dim, self.batch_size, self.train_iterations = noise_dim, batch_size, train_iterations
        self.sample_noise_std, self.label_buffer_size = float(sample_noise_std), label_buffer_size
        self._center = torch.as_tensor((self.goal_high + self.goal_low) / 2, dtype=torch.float32)
        self._half_range = torch.as_tensor((self.goal_high - self.goal_low) / 2, dtype=torch.float32)
        # Weights come from the seed without disturbing torch's global RNG.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.generator = nn.Sequential(
                _mlp(noise_dim, tuple(generator_hidden), self.goal_dim, nn.ReLU), nn.Tanh()
            )
            self.discriminator = _mlp(
                self.goal_dim, tuple(discriminator_hidden), 1, nn.LeakyReLU, negative_slope=LEAKY_SLOPE
            )
        self.generator_optimizer = torch.optim.RMSprop(self.generator.parameters(), lr=learning_rate)
        self.discriminator_optimizer = torch.optim.RMSprop(self.discriminator.parameters(), lr=learning_rate)
        self.torch_rng = torch.Generator().manual_seed(seed)
        self._labelled_goals = np.zeros((0, self.goal_dim))
        self._labelled_goid = np.zeros(0, dtype=np.float32)
        self.steps = 0
        self.last_losses = {"discriminator": float("nan"), "generator": float("nan")}
        if replay_distance < 0 or on_policy_steps < 0:
            raise ValueError("GoalGAN needs replay_distance >= 0 and on_policy_steps >= 0")
        self.replay_distance = float(replay_distance)
        self.on_policy_steps = int(on_policy_steps) if replay_distance > 0 else 0
        self.replay = np.zeros((0, self.goal_dim))

    @property
    def serves_old_goals(self) -> bool:
        """With a replay the old goals come from it (the anchor's `all_goals.sample(num_old_goals)`)."""
        return self.replay_distance > 0 and len(self.replay) > 0

    def add_states(self, states: np.ndarray) -> int:
        """Add states to the replay: each farther than replay_distance from every kept one; returns how many."""
        if self.replay_distance <= 0:
            return 0
        states = as_goal_array(states, self.goal_dim, "replay states")
        if len(self.replay) and len(states):
            states = states[pairwise_distances(states, self.replay).min(axis=1) > self.replay_distance]
        added: list[np.ndarray] = []
        for state in states:  # greedy, in order, among the batch's own states (StateCollection's _process_states)
            if added and np.min(np.linalg.norm(np.asarray(added) - state, axis=1)) <= self.replay_distance:
                continue
            added.append(state)
        if added:
            self.replay = np.concatenate([self.replay, np.asarray(added)])[-MAX_REPLAY:]
        return len(added)

    def sample_old(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """The old goals: n replay states, without replacement while the replay holds n, with it beyond."""
        return self.replay[rng.choice(len(self.replay), size=n, replace=n > len(self.replay))].copy()

    @property
    def ready(self) -> bool:
        """True after the first training step."""
        return self.steps > 0

    @property
    def goals(self) -> np.ndarray:
        """The GOID goals among the labelled goals the GAN trains on."""
        return self._labelled_goals[self._labelled_goid > 0.5].copy()

    def generate(self, n: int) -> np.ndarray:
        """Raw generator outputs (n, D) in goal coordinates, without the sampling noise."""
        with torch.no_grad():
            z = torch.randn(n, self.noise_dim, generator=self.torch_rng)
            return (self.generator(z) * self._half_range + self._center).double().numpy()

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Generator samples plus N(0, sample_noise_std^2) noise per component, clipped."""
        raw = self.generate(n)
        return self._clip(raw + rng.normal(0.0, self.sample_noise_std, size=raw.shape))

    def update(
        self,
        goid_goals: np.ndarray,
        labels: np.ndarray,
        all_goals: np.ndarray,
        visited: np.ndarray | None = None,
    ) -> int:
        """Add the labelled goals to the FIFO and train `train_iterations` steps; returns goals added."""
        all_goals = as_goal_array(all_goals, self.goal_dim, "all_goals")
        labels = np.asarray(labels)
        if labels.shape != (len(all_goals),):
            raise ValueError(f"labels must be ({len(all_goals)},), got {labels.shape}")
        known = labels != LABEL_UNLABELED
        self._labelled_goals = np.concatenate([self._labelled_goals, all_goals[known]])[
            -self.label_buffer_size :
        ]
        self._labelled_goid = np.concatenate(
            [self._labelled_goid, (labels[known] == LABEL_GOID).astype(np.float32)]
        )[-self.label_buffer_size :]
        if len(self._labelled_goals):
            self.train(self.train_iterations)
        self.add_states(all_goals[labels == LABEL_GOID])
        return int(known.sum())

    def train(self, iterations: int) -> dict[str, float]:
        """LSGAN steps on the stored labelled goals (one discriminator and one generator step each)."""
        goals = (torch.as_tensor(self._labelled_goals, dtype=torch.float32) - self._center) / self._half_range
        goid = torch.as_tensor(self._labelled_goid, dtype=torch.float32)
        for _ in range(iterations):
            rows = torch.randint(0, len(goals), (self.batch_size,), generator=self.torch_rng)
            real, y = goals[rows], goid[rows]
            fake = self.generator(
                torch.randn(self.batch_size, self.noise_dim, generator=self.torch_rng)
            ).detach()
            d_real = self.discriminator(real).squeeze(-1)
            d_fake = self.discriminator(fake).squeeze(-1)
            d_loss = (y * (d_real - LSGAN_B) ** 2 + (1 - y) * (d_real - LSGAN_A) ** 2).mean() + (
                (d_fake - LSGAN_A) ** 2
            ).mean()
            self.discriminator_optimizer.zero_grad()
            d_loss.backward()
            self.discriminator_optimizer.step()

            z = torch.randn(self.batch_size, self.noise_dim, generator=self.torch_rng)
            g_loss = ((self.discriminator(self.generator(z)).squeeze(-1) - LSGAN_C) ** 2).mean()
            self.generator_optimizer.zero_grad()
            g_loss.backward()
            self.generator_optimizer.step()
            self.last_losses = {"discriminator": d_loss.item(), "generator": g_loss.item()}
        self.steps += 1
        return self.last_losses

    def state_dict(self) -> tuple[Tensors, Metadata]:
        """Weights, RMSProp state, torch RNG state and the labelled-goal FIFO, as numpy arrays."""
        tensors: Tensors = {
            "labelled_goals": self._labelled_goals.copy(),
            "labelled_goid": self._labelled_goid.copy(),
            "torch_rng": self.torch_rng.get_state().numpy().copy(),
            "replay": self.replay.copy(),
        }
        for prefix, module in (("generator", self.generator), ("discriminator", self.discriminator)):
            for key, value in module.state_dict().items():
                tensors[f"{prefix}/{key}"] = value.detach().numpy().copy()
        for prefix, optimizer in (
            ("generator_optimizer", self.generator_optimizer),
            ("discriminator_optimizer", self.discriminator_optimizer),
        ):
            for index, state in optimizer.state_dict()["state"].items():
                for key, value in state.items():
                    tensors[f"{prefix}/{index}/{key}"] = torch.as_tensor(value).detach().numpy().copy()
        return tensors, {"steps": str(self.steps)}

    def load_state_dict(self, tensors: Tensors, metadata: Metadata) -> None:
        """Restore everything `state_dict` wrote."""
        self._labelled_goals = as_goal_array(
            tensors["labelled_goals"], self.goal_dim, "labelled_goals"
        ).copy()
        self._labelled_goid = np.asarray(tensors["labelled_goid"], dtype=np.float32).copy()
        self.torch_rng.set_state(torch.from_numpy(np.ascontiguousarray(tensors["torch_rng"], dtype=np.uint8)))
        for prefix, module in (("generator", self.generator), ("discriminator", self.discriminator)):
            module.load_state_dict(
                {key: torch.from_numpy(tensors[f"{prefix}/{key}"].copy()) for key in module.state_dict()}
            )
        for prefix, optimizer in (
            ("generator_optimizer", self.generator_optimizer),
            ("discriminator_optimizer", self.discriminator_optimizer),
        ):
            state: dict[int, dict[str, torch.Tensor]] = {}
            for name, value in tensors.items():
                parts = name.split("/")
                if len(parts) == 3 and parts[0] == prefix:
                    state.setdefault(int(parts[1]), {})[parts[2]] = torch.from_numpy(value.copy())
            optimizer.load_state_dict(
                {"state": state, "param_groups": optimizer.state_dict()["param_groups"]}
            )
        self.steps = int(metadata.get("steps", "0"))
        if "replay" in tensors:  # checkpoints from before the replay have none
            self.replay = as_goal_array(tensors["replay"], self.goal_dim, "replay").copy()
