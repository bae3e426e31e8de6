"""
The terms of ForgER's (DQfD's) loss that do not depend on how a learner represents its Q-values: the bootstrapped
1-step and n-step targets, the large-margin loss on demonstration samples, and the importance-weighted mean.
"""

import torch as th

from sb3_forger.common.type_aliases import TensorObs
from sb3_forger.forger.replay_buffer import ForgERReplaySamples


def concat_observations(*batches: TensorObs) -> TensorObs:
    """
    Stack several observation batches so that one forward pass evaluates them all.

    :param batches: Observation batches of the same space.
    :return: Their concatenation along the batch dimension (per key for ``Dict`` observations).
    """
    if isinstance(batches[0], dict):
        return {key: th.cat([batch[key] for batch in batches]) for key in batches[0]}  # type: ignore[index]
    return th.cat(batches)  # type: ignore[arg-type]


def bootstrapped_targets(batch: ForgERReplaySamples, bootstrap_values: th.Tensor) -> th.Tensor:
    """
    The 1-step and n-step targets ``y_1 = r + gamma * V(s')`` and ``y_n = sum_j gamma^j r_{t+j} + gamma^k * V(s_{t+k})``
    (the discounts are 0 after a true termination).

    :param batch: The batch, with its rewards, n-step returns and discounts, each ``(batch,)``.
    :param bootstrap_values: ``V`` at ``s'`` (row 0) and at ``s_{t+k}`` (row 1): ``(2, batch)``, or ``(2, batch, n)``
        for a distribution of ``n`` quantiles.
    :return: The targets, shaped like ``bootstrap_values``.
    """
    trailing = (1,) * (bootstrap_values.dim() - 2)
    returns = th.stack([batch.rewards, batch.nstep_returns]).view(2, -1, *trailing)
    discounts = th.stack([batch.discounts, batch.nstep_discounts]).view(2, -1, *trailing)
    return returns + discounts * bootstrap_values


def large_margin_loss(
    q_values: th.Tensor, batch: ForgERReplaySamples, margin: float, normalization: str, temperature: float = 0.0
) -> th.Tensor:
    """
    DQfD's supervised loss ``L_E = max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E)`` on the batch's demonstration samples,
    with ``l = margin`` for every ``a != a_E`` and 0 for ``a_E``, importance-weighted like the TD terms.

    With ``temperature = t > 0`` the max is the smooth one, ``t * logsumexp([Q(s, .) + l(a_E, .)] / t)``, so that
    ``L_E = -t * log softmax([Q(s, .) + l(a_E, .)] / t)[a_E]``: a cross-entropy with a margin. The hard max prefers
    no action in a state where the demonstrated actions disagree and none is taken more than half the time (ties
    between all actions minimise its expectation); the smooth one always ranks the most demonstrated action first.

    :param q_values: ``Q(s, .)`` for the batch, ``(batch, n_actions)`` (a distributional learner passes the mean of
        its quantiles).
    :param batch: The batch: its actions are ``a_E`` where ``margin_weights`` is 1.
    :param margin: The expert margin.
    :param normalization: ``"batch"``: summed over demonstration samples and divided by the batch size (DQfD's mean
        over a mixed minibatch, so the term fades with the demo share); ``"demo"``: averaged over demonstration
        samples only.
    :param temperature: 0 for the hard max (DQfD's), or the smooth max's temperature, in the units of Q.
    :return: The loss (a scalar).
    """
    actions = batch.actions.unsqueeze(1)
    q_expert = q_values.gather(1, actions)
    q_with_margin = (q_values + margin).scatter(1, actions, q_expert)
    if temperature > 0:
        largest = temperature * th.logsumexp(q_with_margin / temperature, dim=1)
    else:
        largest = q_with_margin.max(dim=1).values
    margin_gap = largest - q_expert.squeeze(1)
    samples = batch.margin_weights.sum().clamp(min=1.0) if normalization == "demo" else batch.actions.shape[0]
    return (batch.weights * batch.margin_weights * margin_gap).sum() / samples


def weighted_mean(per_sample: th.Tensor, weights: th.Tensor) -> th.Tensor:
    """
    The importance-weighted mean over the batch of per-sample losses.

    :param per_sample: Losses of shape ``(..., batch)`` (e.g. the 1-step and n-step rows).
    :param weights: The importance-sampling weights, ``(batch,)``.
    :return: The means, of shape ``(...)``.
    """
    return (weights * per_sample).mean(dim=-1)


def quantile_huber_loss_per_sample(current_quantiles: th.Tensor, target_quantiles: th.Tensor) -> th.Tensor:
    """
    QR-DQN's quantile Huber loss (``kappa = 1``) of each sample, summed over the current quantiles and averaged over
    the target quantiles as sb3-contrib's ``quantile_huber_loss(..., sum_over_quantiles=True)`` does, but not
    averaged over the batch, so that importance weights can be applied (the mean over the batch is sb3-contrib's).

    :param current_quantiles: The estimated quantiles ``theta_i(s, a)``, ``(..., n_quantiles)``, at the midpoints
        ``tau_i = (i + 0.5) / n_quantiles``.
    :param target_quantiles: The target quantiles, ``(..., n_target_quantiles)``; the leading dimensions broadcast
        against those of ``current_quantiles`` (e.g. ``(2, batch, n)`` targets for ``(batch, n)`` estimates).
    :return: The loss of each sample, of the broadcast leading shape ``(...)``.
    """
    n_quantiles = current_quantiles.shape[-1]
    cum_prob = (th.arange(n_quantiles, device=current_quantiles.device, dtype=current_quantiles.dtype) + 0.5) / n_quantiles
    # (..., n_quantiles, n_target_quantiles): every target quantile against every estimate
    pairwise_delta = target_quantiles.unsqueeze(-2) - current_quantiles.unsqueeze(-1)
    abs_delta = pairwise_delta.abs()
    huber = th.where(abs_delta > 1, abs_delta - 0.5, 0.5 * pairwise_delta**2)
    # the asymmetric weight |tau_i - 1{delta < 0}| makes theta_i the tau_i-quantile of the target distribution
    loss = (cum_prob.unsqueeze(-1) - (pairwise_delta.detach() < 0).to(huber.dtype)).abs() * huber
    return loss.sum(dim=-2).mean(dim=-1)
