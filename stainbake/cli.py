"""The ``stainbake`` command.

    stainbake MODEL [options]          bake rain stains into a textured glTF (the default)
    stainbake preview FILE.glb         render a preview image (before/after with --compare)
    stainbake batch DIR                bake every model in a folder
    stainbake bench sdf|sim|effects|accuracy
    stainbake cache info|clear|verify

Exit codes: 0 ok, 1 the bake failed, 2 bad input or configuration, 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from stainbake.errors import ConfigError, Interrupted, StainbakeError

SUBCOMMANDS = ("preview", "batch", "bench", "cache", "scenes")
MODEL_SUFFIXES = (".obj", ".ply", ".stl", ".gltf", ".glb")


class _Parser(argparse.ArgumentParser):
    """argparse that reports usage errors as our one-line ConfigError (exit 2)."""

    def error(self, message):
        raise ConfigError(f"{self.prog}: {message} (see {self.prog} --help)")


def _bake_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="stainbake",
        description="Age a 3D asset with physically simulated rain: SPH rain falls on the model,\n"
                    "clings, runs and drips, carries and leaves dirt; the stains are baked into\n"
                    "texture maps and a textured glTF (.glb).",
        epilog="examples:\n"
               "  stainbake chair.obj                        standard quality, default scene\n"
               "  stainbake facade.glb --scene soot --preset final --device cuda\n"
               "  stainbake prop.obj --preset draft --set simulate.duration=4\n\n"
               "other commands: stainbake preview|batch|bench|cache|scenes (each has --help)\n"
               "exit codes: 0 ok, 1 bake failed, 2 bad input or config, 130 interrupted",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model", metavar="MODEL", help="OBJ, PLY, STL, glTF or GLB file")
    p.add_argument("-o", "--out", metavar="OUT_DIR",
                   help="output folder (default: <model folder>/<name>_stained)")
    p.add_argument("--scene", default="default", metavar="NAME|FILE.toml",
                   help="weathering recipe: which effects and how strong (default: default; "
                        "`stainbake scenes` lists them)")
    p.add_argument("--preset", default="standard", metavar="NAME|FILE.toml",
                   help="quality preset: draft, standard, final (default: standard)")
    p.add_argument("--device", type=device_name, metavar="cpu|cuda|cuda:N",
                   help="where Warp kernels run (default: cuda when a GPU is present, else cpu)")
    p.add_argument("--cache-dir", metavar="DIR", help="stage cache folder (default: ~/.cache/stainbake)")
    p.add_argument("--force", action="store_true", help="recompute every stage, ignoring the cache")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed of the rain (default: 0)")
    p.add_argument("--up", choices=("y", "z"), default="y",
                   help="the model's up axis; rain falls along -up (default: y, the glTF/OBJ convention)")
    p.add_argument("--uv", choices=("keep", "auto"), default="keep", dest="uv_mode",
                   help="keep the model's UVs (default) or unwrap every part anew with xatlas")
    p.add_argument("--base-texture", metavar="FILE", help="albedo image for a model with UVs and no texture")
    p.add_argument("--texture-size", type=int, metavar="PX", help="override the preset's texture size")
    p.add_argument("--atlas", action="store_true", help="bake all parts into one texture atlas")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override one preset setting, e.g. --set simulate.duration=2.0 (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress bars or table")
    p.add_argument("--debug", action="store_true", help="show tracebacks for failures")
    return p


def device_name(text: str) -> str:
    """argparse type: 'cpu', 'cuda' or 'cuda:N'."""
    if text in ("cpu", "cuda") or (text.startswith("cuda:") and text[5:].isdigit()):
        return text
    raise argparse.ArgumentTypeError(f"{text!r} is not cpu, cuda or cuda:N")


def _parse_value(text: str):
    import tomllib

    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def preset_overrides(args) -> dict:
    overrides: dict[str, dict] = {}
    for item in args.set:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise ConfigError(f"--set {item!r} must look like TABLE.KEY=VALUE, e.g. simulate.duration=2.0")
        name, value = item.split("=", 1)
        table, key = name.split(".", 1)
        overrides.setdefault(table, {})[key] = _parse_value(value)
    if args.texture_size:
        overrides.setdefault("bake", {})["texture_size"] = args.texture_size
    if args.atlas:
        overrides.setdefault("bake", {})["atlas"] = True
    return overrides


def cmd_bake(argv: list[str]) -> int:
    args = _bake_parser().parse_args(argv)
    from stainbake.bakery import bake
    from stainbake.device import quiet_warp

    quiet_warp(errors_only=not args.debug)

    bake(model=Path(args.model), out_dir=Path(args.out) if args.out else None, scene=args.scene,
         preset=args.preset, overrides=preset_overrides(args), device=args.device,
         cache_dir=args.cache_dir, force=args.force, seed=args.seed, up=args.up,
         uv_mode=args.uv_mode, base_texture=Path(args.base_texture) if args.base_texture else None,
         quiet=args.quiet)
    return 0


def cmd_preview(argv: list[str]) -> int:
    p = _Parser(prog="stainbake preview",
                description="Render a .glb off-screen (pyvista, headless EGL) to a PNG; with "
                            "--compare, the original model beside the baked one.")
    p.add_argument("glb", metavar="FILE.glb")
    p.add_argument("-o", "--out", default=None, metavar="PNG", help="image to write (default: FILE_preview.png)")
    p.add_argument("--compare", metavar="MODEL", help="the original model, shown on the left")
    p.add_argument("--size", default="1200x900", metavar="WxH", help="image size per view (default 1200x900)")
    p.add_argument("--up", choices=("y", "z"), default="y", help="up axis of the files (default y)")
    p.add_argument("--view", default="front", choices=("front", "back", "left", "right", "iso"),
                   help="camera direction (default front)")
    p.add_argument("--map", dest="show_map", metavar="NAME",
                   help="show a baked map instead of the albedo (dirt, wetness, flow, ...; amounts dark)")
    p.add_argument("--debug", action="store_true")
    args = p.parse_args(argv)
    from stainbake.preview import render_preview

    out = Path(args.out) if args.out else Path(args.glb).with_name(Path(args.glb).stem + "_preview.png")
    try:
        w, h = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size {args.size!r} must look like 1200x900") from None
    render_preview(Path(args.glb), out, compare=Path(args.compare) if args.compare else None,
                   size=(w, h), up=args.up, view=args.view, show_map=args.show_map)
    print(out)
    return 0


def cmd_cache(argv: list[str]) -> int:
    p = _Parser(prog="stainbake cache", description="Inspect or clear the stage cache.")
    p.add_argument("action", choices=("info", "clear", "verify"))
    p.add_argument("--cache-dir", metavar="DIR")
    p.add_argument("--remove-bad", action="store_true", help="with verify: delete damaged artifacts")
    p.add_argument("--debug", action="store_true")
    args = p.parse_args(argv)
    from stainbake.cache import Cache, default_cache_dir

    cache = Cache(args.cache_dir or default_cache_dir())
    if args.action == "info":
        rows = cache.info()
        print(f"cache: {cache.root}")
        total = 0
        for stage, row in rows.items():
            print(f"  {stage:<11} {row['artifacts']:>5} artifacts  {row['bytes'] / 1e6:>10.1f} MB")
            total += row["bytes"]
        print(f"  {'total':<11} {sum(r['artifacts'] for r in rows.values()):>5} artifacts  {total / 1e6:>10.1f} MB")
        return 0
    if args.action == "clear":
        freed = cache.clear()
        print(f"cleared {cache.root} ({freed / 1e6:.1f} MB)")
        return 0
    bad = 0
    for stage, path, problem in cache.verify(remove_bad=args.remove_bad):
        if problem:
            bad += 1
            print(f"BAD  {stage:<11} {path.name}: {problem}" + (" (removed)" if args.remove_bad else ""))
    print(f"checked {cache.root}: {bad} damaged artifact(s)")
    return 1 if bad and not args.remove_bad else 0


def cmd_scenes(argv: list[str]) -> int:
    from stainbake.config import list_presets, list_scenes, load_preset, load_scene

    print("scenes (--scene):")
    for name in list_scenes():
        s = load_scene(name)
        print(f"  {name:<12} effects: {', '.join(sorted(s.effects))}\n  {'':<12} {s.description}")
    print("presets (--preset):")
    for name in list_presets():
        print(f"  {name:<12} {load_preset(name).description}")
    return 0


def cmd_bench(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: stainbake bench sdf|sim|effects|accuracy [options]  (each has --help)")
        return 0 if argv else 2
    which, rest = argv[0], argv[1:]
    import importlib

    modules = {"sdf": "benchmarks.bench_sdf", "sim": "benchmarks.bench_sim",
               "effects": "benchmarks.bench_effects", "accuracy": "stainbake.study.accuracy"}
    modules["patterns"] = "benchmarks.bench_patterns"      # stain patterns, measured (docs/patterns.md)
    if which not in modules:
        raise ConfigError(f"unknown benchmark {which!r}; valid: {', '.join(modules)}")
    root = Path(__file__).resolve().parent.parent
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    try:
        module = importlib.import_module(modules[which])
    except ModuleNotFoundError as exc:
        raise ConfigError(f"stainbake bench {which} needs the source checkout ({exc.name} not found); "
                          "run it from a clone installed with `make test` or `pip install -e .`") from None
    return int(module.run(rest) or 0)


def cmd_batch(argv: list[str]) -> int:
    from stainbake.batch import main as batch_main

    return batch_main(argv)


COMMANDS = {"preview": cmd_preview, "cache": cmd_cache, "scenes": cmd_scenes, "bench": cmd_bench,
            "batch": cmd_batch}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    from stainbake import interrupt

    interrupt.install()
    try:
        if argv and argv[0] in COMMANDS:
            return COMMANDS[argv[0]](argv[1:])
        return cmd_bake(argv)
    except StainbakeError as exc:
        if debug:
            raise
        print(f"stainbake: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except BaseException as exc:
        # After Ctrl-C, whatever surfaces (KeyboardInterrupt, or a library's error from an import
        # the interrupt cut short) is the interrupt.
        if debug or not (isinstance(exc, KeyboardInterrupt) or interrupt.INTERRUPTED.is_set()):
            raise
        print("stainbake: interrupted; finished stages stay in the cache, rerun to continue",
              file=sys.stderr)
        return Interrupted.exit_code


if __name__ == "__main__":
    sys.exit(main())
