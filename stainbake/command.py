"""The command line's shared parts: the options bake and batch both take, defined once, and
turned into one :class:`~stainbake.request.Options`."""

from __future__ import annotations

import argparse

from stainbake.errors import ConfigError
from stainbake.request import Options, parse_sets, valid_tables


class Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as our one-line ConfigError (exit 2)."""

    def error(self, message):
        raise ConfigError(f"{self.prog}: {message} (see {self.prog} --help)")


def device_name(text: str) -> str:
    """argparse type: 'cpu', 'cuda' or 'cuda:N'."""
    if text in ("cpu", "cuda") or (text.startswith("cuda:") and text[5:].isdigit()):
        return text
    raise argparse.ArgumentTypeError(f"{text!r} is not cpu, cuda or cuda:N")


def add_bake_options(p: argparse.ArgumentParser, batch: bool = False) -> None:
    """The options of a bake, shared by ``stainbake MODEL`` and ``stainbake batch DIR``."""
    models = "the models'" if batch else "the model's"
    p.add_argument("--scene", default="default", metavar="NAME|FILE.toml",
                   help="weathering recipe: which effects and how strong (default: default; "
                        "`stainbake scenes` lists them)")
    p.add_argument("--preset", default="standard", metavar="NAME|FILE.toml",
                   help="quality preset: draft, standard, final (default: standard)")
    p.add_argument("--device", type=device_name, metavar="cpu|cuda|cuda:N",
                   help="where Warp kernels run (default: cuda when a GPU is present, else cpu)"
                        + ("; cuda uses every GPU, cuda:N only GPU N" if batch else ""))
    p.add_argument("--cache-dir", metavar="DIR", help="stage cache folder (default: ~/.cache/stainbake)")
    p.add_argument("--force", action="store_true", help="recompute every stage, ignoring the cache")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed of the rain (default: 0)")
    p.add_argument("--up", choices=("y", "z"), default="y",
                   help=f"{models} up axis; rain falls along -up (default: y, the glTF/OBJ convention)")
    p.add_argument("--uv", choices=("keep", "auto"), default="keep", dest="uv_mode",
                   help=f"keep {models} UVs (default) or unwrap every part anew with xatlas")
    p.add_argument("--texture-size", type=int, metavar="PX", help="override the preset's texture size")
    p.add_argument("--atlas", action="store_true", help="bake all parts into one texture atlas")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override one setting of the preset or the scene (repeatable), e.g. "
                        f"--set simulate.duration=2.0, --set effects.adhesion.k_w=800; tables: {valid_tables()}")
    p.add_argument("--allow-outside-refs", action="store_true",
                   help="let a model read textures, materials and buffers outside its own folder")
    p.add_argument("--quiet", action="store_true", help="no progress bars or table")
    p.add_argument("--debug", action="store_true", help="show tracebacks for failures, and Warp's warnings")


def overrides_from_args(args) -> dict:
    """``--set``, ``--texture-size`` and ``--atlas`` as one overrides dict."""
    overrides = parse_sets(args.set)
    if args.texture_size:
        overrides.setdefault("bake", {})["texture_size"] = args.texture_size
    if args.atlas:
        overrides.setdefault("bake", {})["atlas"] = True
    return overrides


def options_from_args(args) -> Options:
    return Options(scene=args.scene, preset=args.preset, overrides=overrides_from_args(args),
                   device=args.device, cache_dir=args.cache_dir, force=args.force, seed=args.seed,
                   up=args.up, uv_mode=args.uv_mode,
                   base_texture=getattr(args, "base_texture", None),
                   allow_outside_refs=args.allow_outside_refs, quiet=args.quiet)
