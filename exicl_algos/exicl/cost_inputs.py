"""Which dimensions the learned cost reads, chosen from the data: those that tell expert steps apart.

In these datasets the non-expert trajectories come from policies trained without the
constraint, so the state dimensions on which their steps differ most from the experts' are
where the constraint binds (docs/exicl.md, "The cost model's inputs").
"""

from __future__ import annotations

import numpy as np

from exicl_algos.metrics import roc_auc

SAMPLE = 20_000  # transitions the per-dimension AUC is measured on (a seeded subsample)


def separating_dims(
    transitions: np.ndarray, is_expert: np.ndarray, candidates: list[int], min_auc: float, seed: int = 0
) -> tuple[int, ...]:
    """The ``candidates`` dims of ``transitions`` (N, D) whose values alone tell ``is_expert`` (N,)
    apart with an AUC (either sign) of at least ``min_auc``, best first; the single best when none is.

    The AUC is measured on at most :data:`SAMPLE` transitions drawn with ``seed``.
    """
    if not 0.5 <= min_auc <= 1.0:
        raise ValueError(f"min_auc must be in [0.5, 1], got {min_auc}")
    if is_expert.all() or not is_expert.any():
        raise ValueError("choosing the cost's inputs needs both expert and non-expert transitions")
    if not candidates:
        raise ValueError("no candidate dimensions to choose the cost's inputs from")
    pick = np.random.default_rng(seed).permutation(len(transitions))[:SAMPLE]
    x, y = transitions[pick], is_expert[pick].astype(float)
    if y.all() or not y.any():  # a subsample of one class: use every transition
        x, y = transitions, is_expert.astype(float)
    aucs = np.array([roc_auc(x[:, d], y) for d in candidates])
    aucs = np.maximum(aucs, 1.0 - aucs)
    order = np.argsort(-aucs, kind="stable")
    chosen = [candidates[i] for i in order if aucs[i] >= min_auc]
    return tuple(chosen or [candidates[order[0]]])
