"""``teleop gym ENV_ID``: Figure 2 on a Gymnasium environment with Box observations and actions."""

from __future__ import annotations

import argparse

from teleop.cli.args import (
    finite_float,
    k_value,
    nonneg_float,
    nonneg_int,
    out_dir,
    positive_int,
    run_trials_int,
    seed_int,
    unit_float,
)


def tile_list(text: str) -> tuple:
    """argparse type: one tiling per observation dimension, comma-separated, each ``W`` (a
    width; the range from the observation's bounds) or ``LO:HI:W`` (range and width)."""
    from teleop.errors import ConfigError
    from teleop.gymrun import TileRange

    out = []
    for part in text.split(","):
        fields = part.strip().split(":")
        try:
            if len(fields) == 1:
                out.append(TileRange(width=finite_float(fields[0])))
            elif len(fields) == 3:
                lo, hi, w = (finite_float(f) for f in fields)
                out.append(TileRange(width=w, low=lo, high=hi))
            else:
                raise argparse.ArgumentTypeError(f"expected W or LO:HI:W per dimension, got {part!r}")
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return tuple(out)


def float_list(text: str) -> tuple[float, ...]:
    """argparse type: numbers >= 0, comma-separated (one per action dimension, or one for all)."""
    return tuple(nonneg_float(p.strip()) for p in text.split(","))


def _add_gym(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "gym", help="the supervised actor-critic on a Gymnasium environment (Box observations and actions)",
        description="Run Figure 2 on a Gymnasium environment: CMACs over the observation, the visitation "
                    "histogram's k, then the actor alone (k = 1, no exploration) against the supervisor alone on "
                    "the same evaluation episodes. Built-in supervisors: mountain_car (MountainCarContinuous-v0), "
                    "pendulum (Pendulum-v1). A module:callable supervisor is a function f(observation) -> action "
                    "or None (not supervising), called with the environment's observation, or a class "
                    "instantiated without arguments whose act(observation) gets teleop's GymObservation "
                    "(.s, .obs, .info, .time). Needs the gym extra.")
    p.add_argument("env_id", metavar="ENV_ID", help="a Gymnasium environment id, e.g. Pendulum-v1")
    p.add_argument("--supervisor", default=None, metavar="NAME|module:callable",
                   help="mountain_car, pendulum, none (the actor alone), or module:callable "
                        "(default: the environment's built-in one)")
    p.add_argument("--trials", type=run_trials_int, default=None, help="training trials, one episode each (default 100; Pendulum-v1 200)")
    p.add_argument("--k", type=k_value, default="auto",
                   help="gain while the supervisor acts: auto (visitation histogram) or a value in [0, 1] "
                        "(default auto)")
    p.add_argument("--seed", type=seed_int, default=0, help="master seed (default 0)")
    p.add_argument("--tiles", type=tile_list, default=None, metavar="W|LO:HI:W,...",
                   help="tile width per observation dimension, or range and width (needed where the "
                        "observation is unbounded); default: the bounds in 10 tiles (or the built-in "
                        "environment's choice)")
    p.add_argument("--tilings", type=positive_int, default=25, metavar="N", help="tilings per CMAC (default 25)")
    p.add_argument("--alpha", type=nonneg_float, default=None, help="actor step size α (default: per environment)")
    p.add_argument("--beta", type=nonneg_float, default=None, help="critic step size β")
    p.add_argument("--gamma", type=unit_float, default=None, help="discount γ")
    p.add_argument("--lam", type=unit_float, default=None, help="trace decay λ")
    p.add_argument("--sigma", type=float_list, default=None, metavar="S[,S...]",
                   help="exploration σ per action dimension (one value: every dimension; default: per environment, "
                        "else a tenth of each action's range)")
    p.add_argument("--td-scale", type=nonneg_float, default=None, help="footnote 3's scale on δ in the actor update")
    p.add_argument("--critic-init", type=finite_float, default=None, help="initial V(s)")
    p.add_argument("--increment", type=nonneg_float, default=None,
                   help="visitation histogram: added per visited tile and trial")
    p.add_argument("--eval-every", type=nonneg_int, default=None, metavar="N",
                   help="evaluate the actor alone every N trials (default trials/10; 0: at the end only)")
    p.add_argument("--eval-episodes", type=positive_int, default=10, metavar="E",
                   help="episodes per evaluation, the same seeds each time (default 10)")
    p.add_argument("--max-steps", type=positive_int, default=None, metavar="N",
                   help="an episode's time limit in steps (default: the environment's)")
    p.add_argument("--out", type=out_dir, default="out/gym", help="output directory (default out/gym)")
    p.set_defaults(func=_cmd_gym)


def _cmd_gym(args: argparse.Namespace) -> int:
    from teleop import gymrun

    learner = {name: getattr(args, name) for name in ("alpha", "beta", "gamma", "lam", "sigma", "td_scale",
                                                      "critic_init") if getattr(args, name) is not None}
    cfg = gymrun.GymConfig(env_id=args.env_id, supervisor=args.supervisor, trials=args.trials, k=args.k,
                           seed=args.seed, tiles=args.tiles, n_tilings=args.tilings, learner=learner,
                           increment=args.increment, eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                           max_steps=args.max_steps)
    return gymrun.main(cfg, args.out)
