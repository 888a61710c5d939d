"""``deltasort animate``: draw a run from its event log into a GIF or an MP4.

``deltasort animate --events E.csv --out run.gif [--scene S] [--fps 20] [--speed-up 5]
[--from-s T0 --to-s T1] [--speed V] [--base-x-mm B0 B1 ...] [--dpi 80] [--json]`` -- one robot
or a line of robots (a ``robot`` column), ``docs/formats.md#animation``. Every option and the
log are checked before anything is drawn.
"""

from __future__ import annotations

from ..files import check_output_file, json_text, read_input_csv
from ..model.scene import load_scene
from ..report.animate import CLI_NAMES, DPI_RANGE, FORMATS, FPS_MAX, animate, check_options
from .core import add_scene_args


def cmd_animate(args) -> int:
    out = check_options(args.out, fps=args.fps, speed_up=args.speed_up, t0=args.from_s, t1=args.to_s,
                        dpi=args.dpi, names=CLI_NAMES)
    check_output_file(out, "--out", (("--events", args.events), ("--scene", args.scene)))
    try:
        events = read_input_csv(args.events, "events", ("status",))
    except ValueError as exc:
        raise ValueError(f"--events: {exc}") from exc
    scene = load_scene(args.scene)
    res = animate(events, scene, out, fps=args.fps, speed_up=args.speed_up, t0=args.from_s, t1=args.to_s,
                  base_x_mm=args.base_x_mm, speed_mm_s=args.speed, dpi=args.dpi, names=CLI_NAMES)
    if args.json:
        print(json_text(res))
    else:
        print(f"animate: {res['frames']} frames of {res['t0_s']:g}..{res['t1_s']:g} s (every "
              f"{res['frame_dt_s']:g} s of the run), {res['robots']} robot(s) at base_x_mm "
              f"{', '.join(f'{b:g}' for b in res['base_x_mm'])}, {res['items']} items -> {res['path']}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("animate", help="draw a run from its event log: GIF (Pillow) or MP4 (ffmpeg) "
                                       "(docs/formats.md#animation)")
    add_scene_args(p)
    p.add_argument("--events", required=True,
                   help="event log CSV of `deltasort simulate --mode continuous --events` or of a line "
                        "(a robot column)")
    p.add_argument("--out", required=True, help=f"animation to write: {' or '.join(FORMATS)} (.mp4 needs ffmpeg)")
    p.add_argument("--fps", type=float, default=20.0, help=f"frames per second, in (0, {FPS_MAX:g}] (default 20)")
    p.add_argument("--speed-up", dest="speed_up", type=float, default=5.0,
                   help="seconds of the run per second of animation, > 0 (default 5)")
    p.add_argument("--from-s", dest="from_s", type=float, default=None,
                   help="first frame's clock, s (default: the log's first time)")
    p.add_argument("--to-s", dest="to_s", type=float, default=None,
                   help="last frame's clock, s (default: the log's last time)")
    p.add_argument("--speed", type=float, default=None,
                   help="belt speed of the run, mm/s (default: the scene's belt_speed_mm_s; the log does not hold it)")
    p.add_argument("--base-x-mm", dest="base_x_mm", type=float, nargs="+", default=None, metavar="B",
                   help="each robot's workspace shift along x, mm (default: inferred from its picked rows)")
    p.add_argument("--dpi", type=int, default=80,
                   help=f"dots per inch of the 4.2 in high figure, in [{DPI_RANGE[0]}, {DPI_RANGE[1]}] (default 80)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=cmd_animate)
