"""Clock-domain arithmetic shared by the recorder (forward) and align (inverse).

A domain clock reads ``t_domain = t_host * (1 + drift_ppm * 1e-6) + offset_s``;
keeping both directions in one module keeps them exact inverses.
"""

from __future__ import annotations

import numpy as np


def host_to_domain(t_host: np.ndarray, offset_s: float, drift_ppm: float) -> np.ndarray:
    return np.asarray(t_host, dtype=np.float64) * (1.0 + drift_ppm * 1e-6) + offset_s


def domain_to_host(t_domain: np.ndarray, offset_s: float, drift_ppm: float) -> np.ndarray:
    return (np.asarray(t_domain, dtype=np.float64) - offset_s) / (1.0 + drift_ppm * 1e-6)


def episode_times(record, t_event: np.ndarray, domain: str) -> np.ndarray:
    """Event times of a raw stream on the episode timeline (host clock, 0 at episode start)."""
    clock = record.clock(domain)
    return domain_to_host(t_event, clock.offset_s, clock.drift_ppm) - record.t_start
