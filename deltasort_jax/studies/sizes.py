"""Every sample size of the studies, in one table: the full reproduction, ``--quick``,
and the test suite's (tests pass these sizes directly; the CLI has no hidden modes).

``SIZES[profile][study]`` holds the keyword arguments of that study's ``run`` (for
the analysis studies -- bounds, lambda_search, calibration, figures -- the defaults
their ``run(quick=...)`` takes from the ``full`` or ``quick`` profile; their tests pass
smaller sizes directly; ``speeds`` of lambda_search is ``np.arange(start, stop, step)``;
``max_gain`` of calibration is (random candidates, generations, children, elite,
beats) of the max-gain search; ``joint_checked`` how many top candidates get the
joint-limit check (none in quick runs));
``GA[profile]`` the GA sizes (population and generations) its GES runs use. Chunk
widths are fixed per profile (``CHUNKS``) so that different sample sizes share their
compiled programs.
"""

from __future__ import annotations

PROFILES = ("full", "quick", "test")
LINE_RULES = ("beat", "free", "every_nth", "every_nth_fallback", "quota", "lanes", "let_pass", "even_flow")

SIZES: dict[str, dict[str, dict]] = {
    # the paper's protocol with statistics: <= 15 min on 2 cores
    "full": {
        "table2": {"beats": 1000, "protocol_beats": 10, "ges_beats": 1000},
        "table3": {"beats": 1000},
        "table4": {"seeds": 200, "beats": 50},
        "matching_speed": {"seeds": 200, "beats": 50, "iters": 10, "grid_seeds": 16, "grid_step": 0.1,
                           "bt_beats": 1000},
        "bounds": {"beats": 200, "ga_beats": 4},
        "lambda_search": {"beats": 50, "seeds": 3, "lambdas": (0.0, 1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0),
                          "speeds": (6.8, 8.41, 0.05), "steps": 30},
        "calibration": {"n_random": 800, "generations": 5, "children": 128, "elite": 24, "beats": 24, "top_k": 5,
                        "rescore_beats": 150, "joint_checked": 60, "max_gain": (600, 4, 96, 16, 8)},
        "figures": {"beats": 100, "ga_beats": 3},
        # the look-ahead planners (issue 12): one-shot instances, fixed drop-off
        "han_oneshot": {"ns": (8, 12, 16, 20), "instances": {8: 1000, 12: 1000, 16: 200, 20: 16},
                        "ga_instances": 16, "ga_ns": (12, 20), "speed": 150.0, "windows": (5, 7, 9, 12), "planners": ("rollout", "beam")},
        "planners_decision": {"beats": 2},
        "planners_continuous": {"streams": 16, "beats": 20, "bracket": (6.0, 10.0), "iters": 7, "chunk": 16,
                                "methods": ("FS (beat scope)", "FS (window)", "GRS (window)", "rollout (window)",
                                            "dp W=9 (window)")},
        "han_continuous": {"streams": 16, "beats": 30, "rates": (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0),
                           "policies": ("FIFO", "nearest", "GRS", "rollout", "dp W=9"), "chunk": 16},
        "planners_paper": {"beats": 50, "speed": 7.0, "orders": ("bottom_to_top", "top_to_bottom"),
                           "planners": ("dp W=9", "rollout", "beam")},
        # the front end (issue 11): filter quality, tolerance, matching speed with the camera
        # the line of robots (issue 13): matching speed per rule and K, overload, winners
        "line": {"streams": 100, "beats": 8, "robots": (1, 2, 3, 4), "rules": LINE_RULES, "iters": 5,
                 "v1_bracket": (2.0, 14.0), "chunk": 50, "densities": (150.0, 450.0), "density_streams": 50,
                 "density_beats": 6, "density_max_robots": 4},
        "vision": {"seeds": 8, "beats": 20, "speed": 7.0, "triggers": (20.0, 40.0, 80.0, 120.0, 170.0, 200.0),
                   "sigmas": (0.0, 0.5, 1.0, 2.0, 4.0), "tols": (0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 19.0),
                   "tol_sigmas": (0.5, 1.0, 2.0), "ms_seeds": 32, "ms_beats": 50, "ms_iters": 7,
                   "ms_bracket": (5.0, 12.0), "ms_strategies": ("FS", "GRS"),
                   "ms_sensings": ("perfect", "camera", "noisy")},
    },
    # small samples: <= 90 s on 2 cores
    "quick": {
        "table2": {"beats": 128, "protocol_beats": 10, "ges_beats": 4},
        "table3": {"beats": 128},
        "table4": {"seeds": 16, "beats": 50},
        "matching_speed": {"seeds": 16, "beats": 50, "iters": 8, "grid_seeds": 4, "grid_step": 0.5,
                           "bt_beats": 128},
        "bounds": {"beats": 12, "ga_beats": 0},
        "lambda_search": {"beats": 12, "seeds": 2, "lambdas": (0.0, 10.0, 100.0, 1000.0), "speeds": (7.0, 8.51, 0.3),
                          "steps": 4},
        "calibration": {"n_random": 40, "generations": 2, "children": 16, "elite": 8, "beats": 8, "top_k": 2,
                        "rescore_beats": 24, "joint_checked": 8, "max_gain": (64, 2, 16, 8, 4)},
        "figures": {"beats": 16, "ga_beats": 3},
        "han_oneshot": {"ns": (8,), "instances": 32, "ga_instances": 0, "speed": 150.0, "windows": (5,),
                        "planners": (), "policies": ("FIFO",)},
        "planners_decision": {"beats": 1},
        "planners_continuous": {"streams": 4, "beats": 4, "bracket": (6.0, 16.0), "iters": 2, "chunk": 4,
                                "methods": ("FS (beat scope)", "FS (window)")},
        "han_continuous": {"streams": 4, "beats": 8, "rates": (1.0, 4.0), "policies": ("FIFO", "rollout"),
                           "chunk": 4},
        "planners_paper": {"beats": 2, "speed": 7.0, "orders": ("bottom_to_top",), "planners": ("rollout",),
                           "policies": ()},
        "line": {"streams": 8, "beats": 6, "robots": (1, 2), "rules": ("beat", "free"), "iters": 3,
                 "v1_bracket": (2.0, 14.0), "chunk": 8, "densities": (), "density_streams": 4, "density_beats": 4},
        "vision": {"seeds": 2, "beats": 10, "speed": 7.0, "triggers": (40.0,), "sigmas": (0.5, 2.0),
                   "tols": (2.0, 8.0, 16.0), "tol_sigmas": (0.5, 2.0), "ms_seeds": 4, "ms_beats": 50,
                   "ms_iters": 3, "ms_bracket": (5.0, 12.0), "ms_strategies": ("GRS",),
                   "ms_sensings": ("perfect", "camera")},
    },
    # the test suite's end-to-end pipeline
    "test": {
        "table2": {"beats": 12, "protocol_beats": 10, "ges_beats": 2},
        "table3": {"beats": 8},
        "table4": {"seeds": 4, "beats": 6},
        "matching_speed": {"seeds": 4, "beats": 6, "iters": 4, "grid_seeds": 2, "grid_step": 2.0,
                           "bt_beats": 12},
    },
}

# GA sizes of each profile (the paper's 100 x 300 in full; compile time does not
# depend on the generations)
GA: dict[str, dict] = {
    "full": {},
    "quick": {"pop_size": 20, "generations": 20, "unroll": 1},
    "test": {"pop_size": 6, "generations": 2, "unroll": 1},
}

# sweep chunk widths (examples per compiled call) of each profile
CHUNKS: dict[str, dict] = {
    "full": {"chunk_single": 2048, "chunk_continuous": 200, "chunk_ga": 64},
    "quick": {"chunk_single": 256, "chunk_continuous": 32, "chunk_ga": 2},
    "test": {"chunk_single": 256, "chunk_continuous": 32, "chunk_ga": 2},
}


def profile_for(quick: bool) -> str:
    """The CLI's profile: ``quick`` or ``full``."""
    return "quick" if quick else "full"
