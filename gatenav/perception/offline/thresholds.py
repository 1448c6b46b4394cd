"""Decision thresholds of the gate-present and visibility heads, picked on a validation split.

A head trained on few negatives is not calibrated at 0.5 (issue 13: the shipped Frontnet's gate-present
head said "gate" on every gate-free frame), and the balance of a split decides where its best cut lies.
Each threshold maximises the *balanced accuracy* (mean of the true-positive and true-negative rates) on
the validation split, so a rare class counts as much as a common one:

* ``present``: every frame, positive = the gate is present (``gate_present`` label);
* ``visible``: the corners of the frames with a gate present, positive = the corner is visible.

Candidates are the midpoints between consecutive distinct scores, within ``[LOW, HIGH]`` (a cut at the
extremes is a head that learnt nothing). A split without both classes keeps ``DEFAULT`` and says so.
The runtime (``perception.runtime``) reads them from the weight file's metadata.
"""

from __future__ import annotations

import numpy as np

from gatenav.perception.models.decode import VIS_THRESHOLD as DEFAULT

LOW, HIGH = 0.02, 0.98


def best_threshold(score: np.ndarray, positive: np.ndarray) -> tuple[float, float | None]:
    """(threshold, balanced accuracy at it); ``(DEFAULT, None)`` when one class is missing."""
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
    bal = 0.5 * (tn / n_neg + (n_pos - fn) / n_pos)
    distinct = np.flatnonzero(np.diff(s) > 0)  # a cut between s[i] and s[i + 1]
    cuts = 0.5 * (s[distinct] + s[distinct + 1])
    ok = (cuts >= LOW) & (cuts <= HIGH)
    if not ok.any():
        return DEFAULT, float(0.5 * ((s < DEFAULT)[~y].mean() + (s >= DEFAULT)[y].mean()))
    i = int(np.argmax(np.where(ok, bal[distinct], -1.0)))
    return float(cuts[i]), float(bal[distinct][i])


def pick_thresholds(vis_prob: np.ndarray, present_prob: np.ndarray, visible: np.ndarray,
                    gate_present: np.ndarray) -> dict:
    """{"present": t, "visible": t, "balanced_accuracy": {...}, "n": {...}} from a split's head outputs."""
    present = np.asarray(gate_present, dtype=bool)
    tp, bp = best_threshold(present_prob, present)
    tv, bv = best_threshold(np.asarray(vis_prob)[present], np.asarray(visible, dtype=bool)[present])
    return {"present": tp, "visible": tv, "balanced_accuracy": {"present": bp, "visible": bv},
            "n": {"frames": int(len(present)), "gate_free": int((~present).sum()),
                  "corners_invisible": int((~np.asarray(visible, dtype=bool)[present]).sum())},
            "rule": "max balanced accuracy on the validation split (perception/offline/thresholds.py)"}
