"""Spin graph, the pairs: two keyframes' unwrapped strips (``gtr.pgo.spin_strips``) → the shift δ_j − δ_i
between their corrections about the axis, by circular normalised cross-correlation over the whole circle.

Degrees; keyframes indexed as the strips are. A pair is ``(i, j, δ_j − δ_i, weight)`` with i < j (the
weight: the correlation peak); what uses them: ``gtr.pgo.spin_solve`` through ``gtr.pgo.spin``.
"""

from __future__ import annotations

import numpy as np

from gtr.pgo.spin_axis import wrap_deg
from gtr.pgo.spin_config import SpinGraphConfig
from gtr.pgo.spin_strips import Strip, strip_rms


def pair_measurements(strips: list[Strip | None], measured: list[int], static: dict[tuple[int, int], float],
                       config: SpinGraphConfig, max_view_deg: float = 180.0, min_contrast: float = 0.0
                       ) -> list[tuple[int, int, float, float]]:
    """(i, j, δ_j − δ_i in degrees, weight) for every pair of strips with a distinct correlation peak.
    ``static[(i, j)]`` is the shift at which appearance fixed to the camera (shading the background did not
    remove, a busy print's median) lines up: the correlation there is ignored (±``static_exclusion_deg``).
    Pairs the tracker turned less than twice that apart are measured only with ``still_pairs``: a tracker
    that reads a plain can as still while it turns leaves the print's shift as the only peak outside the
    exclusion (noisy held-out bottle s2003, 83° tracked), and a truly still object leaves no distinct one.
    Pairs the tracker turned more than ``max_view_deg`` apart (mod 360°) are not measured (the shape
    strips: a protrusion seen from two sides shows two parts of it, and the pair reads their offset). Pairs
    whose two strips both have an RMS under ``min_contrast`` of the strips' 90th percentile are not measured:
    two keyframes that see none of a banded print's marks hold only residual shading fixed to the camera,
    and their pair reads a shift just beside the camera-fixed one (development banded cans s1051 and s1053
    at their true poses: such pairs, both strips at RMS 0.025–0.044, set the turn across the stretch
    without the logo, and the graph passed 70–80° off)."""
    n_t = strips[measured[0]].values.shape[1]
    spectra = {}
    for i in measured:
        s = strips[i]
        spectra[i] = (np.fft.rfft(s.values, axis=1), np.fft.rfft(s.valid, axis=1),
                      np.fft.rfft(s.values ** 2, axis=1))
    rms = {i: strip_rms(strips[i]) for i in measured}
    blank_floor = min_contrast * float(np.percentile(list(rms.values()), 90))
    shifts_deg = np.arange(n_t) * config.bin_deg
    exclusion = int(round(config.exclusion_deg / config.bin_deg))
    out = []
    for a_pos, i in enumerate(measured):
        fa, ma, qa = spectra[i]
        for j in measured[a_pos + 1:]:
            if abs(wrap_deg(static[(i, j)])) > max_view_deg:   # seen from too different directions
                continue
            if max(rms[i], rms[j]) < blank_floor:   # both strips blank: only camera-fixed residue to read
                continue
            fb, mb, qb = spectra[j]
            # c(s) = Σ_θ A(θ) B(θ + s), over the height rows.
            corr = np.fft.irfft((np.conj(fa) * fb).sum(0), n=n_t)
            overlap = np.fft.irfft((np.conj(ma) * mb).sum(0), n=n_t)
            energy_a = np.fft.irfft((np.conj(qa) * mb).sum(0), n=n_t)
            energy_b = np.fft.irfft((np.conj(ma) * qb).sum(0), n=n_t)
            ncc = corr / np.sqrt(np.maximum(energy_a * energy_b, 1e-12))
            ncc[overlap < config.min_overlap * min(strips[i].valid.sum(), strips[j].valid.sum())] = -1.0
            if config.static_exclusion_deg > 0:
                if abs(static[(i, j)]) < 2 * config.static_exclusion_deg and not config.still_pairs:
                    continue
                ncc[np.abs(wrap_deg(shifts_deg - static[(i, j)])) <= config.static_exclusion_deg] = -1.0
            best = int(np.argmax(ncc))
            peak = float(ncc[best])
            if peak < config.min_ncc:
                continue
            distance = np.abs((np.arange(n_t) - best + n_t // 2) % n_t - n_t // 2)
            # The best other local maximum (a periodic print's next stripe), not the peak's own shoulder.
            peaks = (ncc > np.roll(ncc, 1)) & (ncc >= np.roll(ncc, -1)) & (distance > exclusion)
            rival = float(ncc[peaks].max(initial=-1.0))
            if peak - rival < config.min_margin:
                continue
            left, right = ncc[(best - 1) % n_t], ncc[(best + 1) % n_t]
            offset = 0.0
            curvature = left - 2 * peak + right
            if curvature < 0 and left > -1 and right > -1:
                offset = 0.5 * (left - right) / curvature
            out.append((i, j, float(wrap_deg(shifts_deg[best] + offset * config.bin_deg)), peak))
    return out
