"""Tests of spikefuse.lit; :func:`make_sim_recordings` writes tiny simulated recordings."""

from __future__ import annotations

from pathlib import Path

SIM_SIZE = (160, 120)  # (W, H)
SIM_SECONDS = 0.3
SIM_PREY_SEEDS = (1, 2, 3)
SIM_FREE_SEEDS = (9,)
SIM_TRAJECTORY = {"kind": "zigzag", "speed_m_s": 6.0, "start_distance_m": 2.0,
                  "zigzag_angle_deg": 80.0, "cone_deg": 10.0, "start_elevation_deg": 5.0}


def make_sim_recordings(folder: Path, world: str = "dense-forest",
                        noise_percent: float = 30.0) -> dict[str, list[Path]]:
    """Writes small simulated HDF5 recordings (160×120, 0.3 s, 30 % self-velocity noise): a
    close prey zigzagging in front of the predator (seeds 1–3) and a prey-free run (seed 9).

    Returns:
        ``{"prey": [...], "free": [...]}`` paths.
    """
    from spikefuse.sim.simulate import load_sim_config, simulate

    folder.mkdir(parents=True, exist_ok=True)
    out: dict[str, list[Path]] = {"prey": [], "free": []}
    for kind, seeds in (("prey", SIM_PREY_SEEDS), ("free", SIM_FREE_SEEDS)):
        for seed in seeds:
            cfg = load_sim_config([], world=world, width=SIM_SIZE[0], height=SIM_SIZE[1],
                                  seconds=SIM_SECONDS, seed=seed, prey=kind == "prey",
                                  trajectory=SIM_TRAJECTORY,
                                  self_velocity_noise_percent=noise_percent)
            path = folder / f"{kind}_{seed}.h5"
            simulate(cfg, path, progress=False).close()
            out[kind].append(path)
    return out
