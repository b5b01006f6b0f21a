"""rsl-rl 5.5.1's PPO for K independent learners at once: every network, optimiser and normaliser stacked over a
leading learner dimension.

Learner k owns the k-th block of `n` consecutive worlds; observations arrive as (K·n, dim) and are viewed as
(K, n, dim). Its actor and critic are rsl-rl `MLPModel`s whose state-dict entries are stored here as one tensor
each with a leading (K,) dimension, so a learner's slice is exactly an rsl-rl state dict (`state_dicts`,
`load_state_dicts`). Every step of PPO (rsl_rl/algorithms/ppo.py, storage/rollout_storage.py) is done per
learner, and nothing of one learner's data enters another's arithmetic:

- action noise and the mini-batch permutation come from the learner's own `torch.Generator`;
- GAE, and the advantage normalisation over the learner's own T·n samples;
- the clipped surrogate, the clipped value loss and the entropy bonus, means over the learner's mini-batch; the
  summed loss of all learners has, for each learner's parameters, exactly that learner's gradient;
- the gradient norm of the actor and of the critic clipped separately per learner (`clip_grad_norm_` of each);
- the adaptive learning rate from each learner's own KL on each mini-batch, and Adam with the learner's rate;
- the empirical normalisers of the actor and of the critic, updated after the epochs from the learner's samples.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

import torch
from rsl_rl.utils import resolve_class
from torch.distributions import Normal

from myodex_warp.envs.myodex_env import NU
from myodex_warp.errors import MyoDexError
from myodex_warp.training.config import PpoCfg
from myodex_warp.training.runner import build_actor

# rsl-rl's constants: EmpiricalNormalization's eps, GaussianDistribution's std range, the adaptive schedule's
# bounds and factor, Adam's defaults (torch.optim.Adam), clip_grad_norm_'s eps and the advantages' eps.
NORMALIZER_EPS = 1e-2
LOG_STD_RANGE = (math.log(1e-6), math.log(1e6))
LR_RANGE = (1e-5, 1e-2)
LR_FACTOR = 1.5
ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8
CLIP_EPS = 1e-6
ADVANTAGE_EPS = 1e-8
SIMD_FLOATS = 16
Obs = Mapping[str, torch.Tensor]
"""Observation groups, `policy` and `critic`, each (rows, dim): a dict or rsl-rl's TensorDict."""


def template_models(
  obs: Obs, actor_cfg: dict, critic_cfg: dict, obs_groups: dict, num_actions: int = NU
) -> tuple[torch.nn.Module, torch.nn.Module]:
  """One rsl-rl actor of `num_actions` actions (the MyoHand's by default) and critic as `rsl_rl_cfg` describes
  them: the layout (names, shapes) of a learner."""
  return build_actor(obs, actor_cfg, obs_groups, num_actions), _build_critic(obs, critic_cfg, obs_groups)


def _build_critic(obs: Obs, critic_cfg: dict, obs_groups: dict) -> torch.nn.Module:
  cls, kwargs = resolve_class(critic_cfg)
  return cls(obs, obs_groups, "critic", 1, **kwargs)


class StackedModel:
  """K rsl-rl MLPModels of one layout as stacked tensors: `params` (trained) and `buffers` (the normaliser).

  `forward` is the model's MLP on its normalised observation group(s); the layers are `mlp.<i>.weight` (out, in)
  and `mlp.<i>.bias`, ELU between them as rsl-rl's MLP (`activation` must be `elu`).
  """

  def __init__(self, template: torch.nn.Module, k: int, device: torch.device | str):
    self.obs_groups = list(template.obs_groups)
    self.normalize = bool(template.obs_normalization)
    state = template.state_dict()
    names = dict(template.named_parameters())
    self.params = {name: state[name].unsqueeze(0).repeat(k, *[1] * state[name].dim()).to(device).requires_grad_() for name in names}
    self.buffers = {name: state[name].unsqueeze(0).repeat(k, *[1] * state[name].dim()).to(device) for name in state if name not in names}
    self.layers = sorted({int(name.split(".")[1]) for name in names if name.startswith("mlp.")})
    self.activation = template.mlp[1]
    if not isinstance(self.activation, torch.nn.ELU):
      raise MyoDexError(f"the batched learners support the elu activation only, got {type(self.activation).__name__}")

  def state_dict(self, k: int) -> dict[str, torch.Tensor]:
    """Learner k's rsl-rl state dict (copies on the CPU)."""
    return {name: t[k].detach().cpu().clone() for name, t in {**self.params, **self.buffers}.items()}

  def load_state_dict(self, k: int, state: dict[str, torch.Tensor]) -> None:
    expected = set(self.params) | set(self.buffers)
    if set(state) != expected:
      raise MyoDexError(f"a state dict with keys {sorted(set(state) ^ expected)} missing or unexpected for this network")
    with torch.no_grad():
      for name, t in {**self.params, **self.buffers}.items():
        if state[name].shape != t.shape[1:]:
          raise MyoDexError(f"{name} has shape {tuple(state[name].shape)}; this network needs {tuple(t.shape[1:])}")
        t[k].copy_(state[name])

  def latent(self, obs: Obs, k: int) -> torch.Tensor:
    """The normalised input (K, n, dim) of observations with K·n rows."""
    x = torch.cat([obs[g] for g in self.obs_groups], dim=-1).reshape(k, -1, sum(obs[g].shape[-1] for g in self.obs_groups))
    if self.normalize:
      x = (x - self.buffers["obs_normalizer._mean"]) / (self.buffers["obs_normalizer._std"] + NORMALIZER_EPS)
    return x

  def forward(self, x: torch.Tensor) -> torch.Tensor:
    """(K, n, dim) normalised inputs to (K, n, out)."""
    for i in self.layers:
      weight, bias = self.params[f"mlp.{i}.weight"], self.params[f"mlp.{i}.bias"]
      out = weight.shape[1]
      # A batched matmul of one learner takes another BLAS path than one of several when a layer has fewer
      # outputs than a vector (the critic's single value); zero rows up to a vector's width keep every
      # learner's result the same whatever K.
      pad = max(SIMD_FLOATS - out, 0)
      weight, bias = torch.nn.functional.pad(weight, (0, 0, 0, pad)), torch.nn.functional.pad(bias, (0, pad))
      x = torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))[..., :out]
      if i != self.layers[-1]:
        x = self.activation(x)
    return x

  def update_normalization(self, x: torch.Tensor, keep: torch.Tensor | None = None) -> None:
    """EmpiricalNormalization.update per learner on (K, m, dim) raw inputs; the learners where `keep` (K,) is
    true leave theirs as they are."""
    if not self.normalize:
      return
    b = self.buffers
    kept = {name: value[keep].clone() for name, value in b.items() if name.startswith("obs_normalizer")} if keep is not None else {}
    count_x = torch.tensor(x.shape[1], dtype=b["obs_normalizer.count"].dtype, device=x.device)
    var_x = torch.var(x, dim=1, unbiased=False, keepdim=True)
    mean_x = torch.mean(x, dim=1, keepdim=True)
    b["obs_normalizer.count"] += count_x
    rate = (count_x / b["obs_normalizer.count"]).view(-1, 1, 1)
    delta_mean = mean_x - b["obs_normalizer._mean"]
    b["obs_normalizer._mean"] += rate * delta_mean
    b["obs_normalizer._var"] += rate * (var_x - b["obs_normalizer._var"] + delta_mean * (mean_x - b["obs_normalizer._mean"]))
    b["obs_normalizer._std"] = torch.sqrt(b["obs_normalizer._var"])
    for name, value in kept.items():
      b[name][keep] = value


class BatchedAdam:
  """torch.optim.Adam (default betas, eps, no weight decay) over stacked parameters, a learning rate per learner.

  Its per-learner state is torch's: `step`, `exp_avg`, `exp_avg_sq` of each parameter, so `state_dict(k)` is
  the optimizer state dict that rsl-rl's PPO saves (parameter order: the actor's, then the critic's). As torch's,
  a step leaves the parameters without a gradient and their state as they are: a critic's warm-up steps the
  critic's parameters alone, and the actor's first step after it is its first in Adam's bias correction too.
  """

  def __init__(self, params: Sequence[torch.Tensor], lr: torch.Tensor):
    self.params = list(params)
    self.lr = lr
    k = lr.shape[0]
    self.step_count = [torch.zeros(k, dtype=torch.float64, device=lr.device) for _ in self.params]
    """Each parameter's steps, (K,) each: torch's `step` of every parameter's state."""
    self.exp_avg = [torch.zeros_like(p) for p in self.params]
    self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]

  @torch.no_grad()
  def step(self) -> None:
    beta1, beta2 = ADAM_BETAS
    for p, steps, m, v in zip(self.params, self.step_count, self.exp_avg, self.exp_avg_sq):
      if p.grad is None:
        continue
      steps += 1
      bias1 = 1 - beta1**steps
      bias2_sqrt = (1 - beta2**steps).sqrt()
      step_size = self.lr / bias1
      shape = (-1,) + (1,) * (p.dim() - 1)
      m.lerp_(p.grad, 1 - beta1)
      v.mul_(beta2).addcmul_(p.grad, p.grad, value=1 - beta2)
      denom = (v.sqrt() / bias2_sqrt.to(v.dtype).view(shape)).add_(ADAM_EPS)
      # torch's addcdiv_(m, denom, value=-step_size): the quotient first, then the rate.
      p.add_((m / denom) * (-step_size).to(p.dtype).view(shape))

  def state_dict(self, k: int) -> dict:
    state = {
      i: {"step": torch.tensor(float(steps[k])), "exp_avg": m[k].cpu().clone(), "exp_avg_sq": v[k].cpu().clone()}
      for i, (steps, m, v) in enumerate(zip(self.step_count, self.exp_avg, self.exp_avg_sq))
      if steps[k] > 0
    }
    group = {
      "lr": float(self.lr[k]), "betas": ADAM_BETAS, "eps": ADAM_EPS, "weight_decay": 0, "amsgrad": False,
      "maximize": False, "foreach": None, "capturable": False, "differentiable": False, "fused": None,
      "decoupled_weight_decay": False, "params": list(range(len(self.params))),
    }  # fmt: skip
    return {"state": state, "param_groups": [group]}

  def load_state_dict(self, k: int, data: dict) -> None:
    """Learner k's rate and moments from a torch Adam state dict over the same parameters."""
    group = data["param_groups"][0]
    if len(group["params"]) != len(self.params):
      raise MyoDexError(f"the optimizer state holds {len(group['params'])} parameters; these networks have {len(self.params)}")
    self.lr[k] = group["lr"]
    with torch.no_grad():
      for i, (steps, m, v) in enumerate(zip(self.step_count, self.exp_avg, self.exp_avg_sq)):
        s = data["state"].get(i, data["state"].get(str(i)))
        steps[k] = 0.0 if s is None else float(s["step"])
        m[k] = 0.0 if s is None else s["exp_avg"]
        v[k] = 0.0 if s is None else s["exp_avg_sq"]


@dataclass
class Storage:
  """One rollout of every learner: (T, K, n, ...) tensors, rsl-rl's RolloutStorage per learner."""

  observations: dict[str, torch.Tensor]
  actions: torch.Tensor
  rewards: torch.Tensor
  dones: torch.Tensor
  values: torch.Tensor
  actions_log_prob: torch.Tensor
  mean: torch.Tensor
  std: torch.Tensor
  returns: torch.Tensor
  advantages: torch.Tensor
  step: int = 0

  @staticmethod
  def empty(steps: int, k: int, n: int, obs: Obs, num_actions: int, device) -> Storage:
    z = lambda *shape: torch.zeros(steps, k, n, *shape, device=device)  # noqa: E731
    observations = {key: torch.zeros(steps, k, n, v.shape[-1], dtype=v.dtype, device=device) for key, v in obs.items()}
    return Storage(observations, z(num_actions), z(), z(), z(), z(), z(num_actions), z(num_actions), z(), z())


def _rowwise_exp(x: torch.Tensor) -> torch.Tensor:
  """exp of (K, d) with every learner's row on the same SIMD lanes, whatever K.

  torch's CPU kernels compute most elements with vector code and the last few with scalar code, which can
  differ in the last bit; padding each row to a multiple of 16 floats (one AVX-512 vector) gives every row the
  same split, so a learner's std does not depend on how many learners share the batch.
  """
  pad = -x.shape[-1] % SIMD_FLOATS
  return torch.exp(torch.nn.functional.pad(x, (0, pad)))[..., : x.shape[-1]]


def _clip_grad_norm(params: Sequence[torch.Tensor], max_norm: float) -> None:
  """`nn.utils.clip_grad_norm_` of one network, for each learner (params stacked over the leading dimension);
  a network without gradients (an actor held by `BatchedPPO.critic_only`) is left alone."""
  params = [p for p in params if p.grad is not None]
  if not params:
    return
  # (K, nparams), each learner's norms contiguous as torch's one vector of them: a reduction along a strided
  # dimension would sum in another order for one learner than for several.
  norms = torch.stack([p.grad.flatten(1).norm(dim=1) for p in params], dim=1).norm(dim=1)
  coef = (max_norm / (norms + CLIP_EPS)).clamp(max=1.0)
  for p in params:
    p.grad.mul_(coef.view((-1,) + (1,) * (p.dim() - 1)))


class BatchedPPO:
  """PPO of K learners on K blocks of `n` worlds (see the module docstring); the counterpart of rsl-rl's PPO."""

  def __init__(self, actor: StackedModel, critic: StackedModel, cfg: PpoCfg, generators: Sequence[torch.Generator], n: int, steps: int, obs: Obs):
    self.actor, self.critic, self.cfg = actor, critic, cfg
    self.k, self.n = len(generators), n
    self.generators = list(generators)
    self.device = next(iter(actor.params.values())).device
    self.learning_rate = torch.full((self.k,), cfg.learning_rate, dtype=torch.float64, device=self.device)
    self.optimizer = BatchedAdam([*actor.params.values(), *critic.params.values()], self.learning_rate)
    self.num_actions = actor.params["distribution.log_std_param"].shape[-1]
    self.storage = Storage.empty(steps, self.k, n, obs, self.num_actions, self.device)
    self.frozen_actor_normalizer: torch.Tensor | None = None
    """(K,) bool: the learners whose actor's observation normaliser stays as it starts; None: none of them."""
    self.schedule = cfg.schedule

  def _distribution(self, obs: Obs) -> Normal:
    mean = self.actor.forward(self.actor.latent(obs, self.k))
    log_std = self.actor.params["distribution.log_std_param"].clamp(*LOG_STD_RANGE)
    return Normal(mean, _rowwise_exp(log_std).unsqueeze(1).expand_as(mean))

  def _values(self, obs: Obs) -> torch.Tensor:
    return self.critic.forward(self.critic.latent(obs, self.k)).squeeze(-1)

  @torch.no_grad()
  def act(self, obs: Obs) -> torch.Tensor:
    """(K·n, nu) actions sampled with each learner's own generator; records the transition's first half."""
    dist = self._distribution(obs)
    noise = torch.stack([torch.randn((self.n, self.num_actions), generator=g, device=self.device) for g in self.generators])
    actions = dist.mean + dist.stddev * noise
    s, i = self.storage, self.storage.step
    for key, v in obs.items():
      s.observations[key][i] = v.reshape(self.k, self.n, -1)
    s.actions[i], s.mean[i], s.std[i] = actions, dist.mean, dist.stddev
    s.values[i] = self._values(obs)
    s.actions_log_prob[i] = dist.log_prob(actions).sum(-1)
    return actions.reshape(self.k * self.n, self.num_actions)

  @torch.no_grad()
  def process_env_step(self, rewards: torch.Tensor, dones: torch.Tensor, time_outs: torch.Tensor) -> None:
    """Rewards and dones (K·n,) of the step; time-outs bootstrap with the step's value, as rsl-rl does."""
    s, i = self.storage, self.storage.step
    shape = (self.k, self.n)
    s.rewards[i] = rewards.reshape(shape) + self.cfg.gamma * s.values[i] * time_outs.reshape(shape).float()
    s.dones[i] = dones.reshape(shape).float()
    s.step += 1

  @torch.no_grad()
  def compute_returns(self, obs: Obs) -> None:
    """GAE per world; advantages normalised over each learner's own samples."""
    s, gamma, lam = self.storage, self.cfg.gamma, self.cfg.lam
    last_values = self._values(obs)
    advantage = torch.zeros_like(last_values)
    steps = s.rewards.shape[0]
    for t in reversed(range(steps)):
      next_values = last_values if t == steps - 1 else s.values[t + 1]
      not_terminal = 1.0 - s.dones[t]
      delta = s.rewards[t] + not_terminal * gamma * next_values - s.values[t]
      advantage = delta + not_terminal * gamma * lam * advantage
      s.returns[t] = advantage + s.values[t]
    adv = (s.returns - s.values).transpose(0, 1).reshape(self.k, -1)
    adv = (adv - adv.mean(1, keepdim=True)) / (adv.std(1, keepdim=True) + ADVANTAGE_EPS)
    s.advantages = adv.reshape(self.k, steps, self.n).transpose(0, 1)

  def _flat(self, x: torch.Tensor) -> torch.Tensor:
    # (T, K, n, ...) to (K, T·n, ...) in rsl-rl's order: step-major within each learner, as flatten(0, 1).
    return x.transpose(0, 1).reshape(self.k, -1, *x.shape[3:])

  def update(self) -> dict[str, torch.Tensor]:
    """The epochs of mini-batches of every learner; the mean losses per learner, (K,) each."""
    cfg, s = self.cfg, self.storage
    batch = s.rewards.shape[0] * self.n
    mb = batch // cfg.num_mini_batches
    perms = torch.stack([torch.randperm(cfg.num_mini_batches * mb, generator=g, device=self.device) for g in self.generators])
    obs = {key: self._flat(v) for key, v in s.observations.items()}
    data = {name: self._flat(getattr(s, name)) for name in ("actions", "values", "advantages", "returns", "actions_log_prob", "mean", "std")}
    rows = torch.arange(self.k, device=self.device).unsqueeze(1)
    totals = {key: torch.zeros(self.k, device=self.device) for key in ("value", "surrogate", "entropy")}
    for _ in range(cfg.num_learning_epochs):
      for i in range(cfg.num_mini_batches):
        idx = perms[:, i * mb : (i + 1) * mb]
        b = {name: t[rows, idx] for name, t in data.items()}
        b_obs = {key: v[rows, idx].reshape(self.k * mb, -1) for key, v in obs.items()}
        dist = self._distribution(b_obs)
        log_prob = dist.log_prob(b["actions"]).sum(-1)
        values = self._values(b_obs)
        entropy = dist.entropy().sum(-1)
        if self.schedule == "adaptive":
          self._adapt_learning_rate(b["mean"], b["std"], dist)
        ratio = torch.exp(log_prob - b["actions_log_prob"])
        surrogate = -b["advantages"] * ratio
        surrogate_clipped = -b["advantages"] * torch.clamp(ratio, 1.0 - cfg.clip_param, 1.0 + cfg.clip_param)
        surrogate_loss = torch.max(surrogate, surrogate_clipped).mean(1)
        value_clipped = b["values"] + (values - b["values"]).clamp(-cfg.clip_param, cfg.clip_param)
        value_loss = torch.max((values - b["returns"]).pow(2), (value_clipped - b["returns"]).pow(2)).mean(1)
        loss = surrogate_loss + cfg.value_loss_coef * value_loss - cfg.entropy_coef * entropy.mean(1)
        for p in self.optimizer.params:
          p.grad = None
        # Learner k's loss depends on its own slices only, so the sum's gradient is each learner's own.
        loss.sum().backward()
        _clip_grad_norm(list(self.actor.params.values()), cfg.max_grad_norm)
        _clip_grad_norm(list(self.critic.params.values()), cfg.max_grad_norm)
        self.optimizer.step()
        totals["value"] += value_loss.detach()
        totals["surrogate"] += surrogate_loss.detach()
        totals["entropy"] += entropy.detach().mean(1)
    with torch.no_grad():
      for model, keep in ((self.actor, self.frozen_actor_normalizer), (self.critic, None)):
        model.update_normalization(torch.cat([obs[g] for g in model.obs_groups], dim=-1), keep)
    s.step = 0
    return {key: total / (cfg.num_learning_epochs * cfg.num_mini_batches) for key, total in totals.items()}

  @contextmanager
  def critic_only(self, learning_rate: float | None = None) -> Iterator[None]:
    """The block's updates train every learner's critic alone, at `learning_rate` where given: what
    `runner.critic_only` does to rsl-rl's PPO, for each learner.

    The actors take no gradient, so Adam leaves them and their moments as they are; the adaptive schedule is
    held, and each learner's rate is restored after the block, so that its actor's first update takes it.
    """
    params, schedule, rates = list(self.actor.params.values()), self.schedule, self.learning_rate.clone()
    for param in params:
      param.requires_grad_(False)
    self.schedule = "fixed"
    if learning_rate is not None:
      self.learning_rate.fill_(learning_rate)
    try:
      yield
    finally:
      for param in params:
        param.requires_grad_(True)
      self.schedule = schedule
      self.learning_rate.copy_(rates)

  @torch.no_grad()
  def _adapt_learning_rate(self, old_mean: torch.Tensor, old_std: torch.Tensor, dist: Normal) -> None:
    # Compared in float32 with the thresholds, as rsl-rl compares its float32 KL with Python floats.
    kl = torch.distributions.kl_divergence(Normal(old_mean, old_std), Normal(dist.mean, dist.stddev)).sum(-1).mean(1)
    lr, target = self.learning_rate, self.cfg.desired_kl
    lower = torch.clamp(lr / LR_FACTOR, min=LR_RANGE[0])
    higher = torch.clamp(lr * LR_FACTOR, max=LR_RANGE[1])
    lr.copy_(torch.where(kl > target * 2.0, lower, torch.where((kl < target / 2.0) & (kl > 0.0), higher, lr)))

  def save(self, k: int) -> dict:
    """Learner k in rsl-rl PPO's `save()` format."""
    return {
      "actor_state_dict": self.actor.state_dict(k),
      "critic_state_dict": self.critic.state_dict(k),
      "optimizer_state_dict": self.optimizer.state_dict(k),
    }

  def load(self, k: int, data: dict, optimizer: bool, critic: bool = True) -> None:
    """Learner k from a checkpoint: its actor, with `critic` its critic (both with normalisers), and with
    `optimizer` Adam's state."""
    self.actor.load_state_dict(k, data["actor_state_dict"])
    if critic:
      self.critic.load_state_dict(k, data["critic_state_dict"])
    if optimizer:
      self.optimizer.load_state_dict(k, data["optimizer_state_dict"])
