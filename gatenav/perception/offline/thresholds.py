"""Decision thresholds of the gate-present and visibility heads, picked on a validation split.

A head trained on few negatives is not calibrated at 0.5 (issue 13: the shipped Frontnet's gate-present
head said "gate" on every gate-free frame), and the balance of a split decides where its best cut lies.
On the validation split:

* ``present`` (every frame, positive = the gate is present, ``gate_present``) maximises the *balanced
  accuracy*, the mean of the true-positive and true-negative rates: 10 % of gate-free frames count as
  much as 90 % of gate views, and either error costs a frame;
* ``visible`` (the corners of the frames with a gate) maximises the *F1 score of "invisible"*, the
  harmonic mean of its precision and recall. Balanced accuracy would weigh the rare invisible corner as
  much as all visible ones and call many seen corners unseen (measured: at its cut, recall 0.90 but
  precision 0.62 on validation, 0.34 on a paper-mix test set); to the mission a seen corner called
  unseen is a partial view, which makes it back off near a gate.

Candidates are the midpoints between consecutive distinct scores, within ``[LOW, HIGH]`` (a cut at the
extremes is a head that learnt nothing). A split without both classes keeps ``DEFAULT`` and says so.
The runtime (``perception.runtime``) reads them from the weight file's metadata.
"""

from __future__ import annotations

import numpy as np

from gatenav.perception.models.decode import VIS_THRESHOLD as DEFAULT

LOW, HIGH = 0.02, 0.98


RULES = ("balanced", "f1_below")


def _score_at(rule: str, tn, fn, n_pos: int, n_neg: int):
    """The rule's score of cuts that call ``tn`` negatives and ``fn`` positives "below" (arrays)."""
    if rule == "balanced":
        return 0.5 * (tn / n_neg + (n_pos - fn) / n_pos)
    # F1 of the class below the cut (its true members are the negatives): 2 TP / (2 TP + FP + FN)
    return 2 * tn / (tn + fn + n_neg)


def best_threshold(score: np.ndarray, positive: np.ndarray, rule: str = "balanced") -> tuple[float, float | None]:
    """(threshold, the rule's score at it); ``(DEFAULT, None)`` when one class is missing. ``rule``:
    "balanced" (balanced accuracy) or "f1_below" (F1 of the negatives, the scores below the cut)."""
    if rule not in RULES:
        raise ValueError(f"rule must be one of {', '.join(RULES)}, got {rule!r}")
    s = np.asarray(score, dtype=np.float64).ravel()
    y = np.asarray(positive, dtype=bool).ravel()
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if not n_pos or not n_neg:
        return DEFAULT, None
    order = np.argsort(s, kind="stable")
    s, y = s[order], y[order]
    # cutting just above index i: scores <= s[i] are called negative
    tn = np.cumsum(~y)
    fn = np.cumsum(y)
    val = _score_at(rule, tn, fn, n_pos, n_neg)
    distinct = np.flatnonzero(np.diff(s) > 0)  # a cut between s[i] and s[i + 1]
    cuts = 0.5 * (s[distinct] + s[distinct + 1])
    ok = (cuts >= LOW) & (cuts <= HIGH)
    if not ok.any():
        below = s < DEFAULT
        return DEFAULT, float(_score_at(rule, (below & ~y).sum(), (below & y).sum(), n_pos, n_neg))
    i = int(np.argmax(np.where(ok, val[distinct], -1.0)))
    return float(cuts[i]), float(val[distinct][i])


def pick_thresholds(vis_prob: np.ndarray, present_prob: np.ndarray, visible: np.ndarray,
                    gate_present: np.ndarray) -> dict:
    """{"present": t, "visible": t, "score": {...}, "n": {...}, "rule": ...} from a split's head outputs."""
    present = np.asarray(gate_present, dtype=bool)
    tp, bp = best_threshold(present_prob, present, "balanced")
    tv, fv = best_threshold(np.asarray(vis_prob)[present], np.asarray(visible, dtype=bool)[present], "f1_below")
    return {"present": tp, "visible": tv, "score": {"present_balanced_accuracy": bp, "invisible_f1": fv},
            "n": {"frames": int(len(present)), "gate_free": int((~present).sum()),
                  "corners_invisible": int((~np.asarray(visible, dtype=bool)[present]).sum())},
            "rule": "present: max balanced accuracy; visible: max F1 of invisible corners; on the validation "
                    "split (perception/offline/thresholds.py)"}
