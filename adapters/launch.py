"""``python -m v2g.adapters.launch <kind> [options] -- <host arguments>``: the host's own training script, with V2G.

The launcher changes to the host's folder (GenFusion/GSFixer ``Reconstruction/``, the guidedvd root; hosts read
paths relative to it), puts it first on ``sys.path``, sets ``sys.argv`` to the host arguments, imports the host's
training module, installs the adapter with ``install()`` exactly as the guide says, and then runs the host's own
``if __name__ == "__main__":`` block in that module's namespace: its argument parser, ``safe_state``, GUI server
and training call run unchanged, and they reach the wrapped functions because the module's globals are the ones the
adapter patched. ``adapter.uninstall()`` runs when the block returns or raises.

Example (GenFusion, from anywhere)::

    python -m v2g.adapters.launch genfusion --host-dir ~/GenFusion -- \\
        -s data/scene -m output/scene --repair --outpaint_type sparse ...
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import importlib
import os
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from v2g.errors import ConfigError

from .check_host import HOSTS, HostKind

__all__ = ["launch", "main", "run_main_block"]


def _attr(target: str) -> Any:
    module_name, _, attrs = target.partition(":")
    obj: Any = importlib.import_module(module_name)
    for name in filter(None, attrs.split(".")):
        obj = getattr(obj, name)
    return obj


def _host_dir(kind: HostKind, path: Path) -> Path:
    module = kind.targets["train_module"].replace(".", "/") + ".py"
    for candidate in (*(path / s for s in kind.subdirs), path):
        if (candidate / module).exists():
            return candidate
    raise ConfigError(
        f"launch: no {module} in {str(path)!r}{' or its ' + '/'.join(kind.subdirs) if kind.subdirs else ''}"
        "; pass --host-dir <the host checkout>.",
        actual=str(path),
    )


def run_main_block(module: Any) -> None:
    """Executes the ``if __name__ == "__main__":`` block of ``module``'s source in ``module``'s own namespace."""
    file = getattr(module, "__file__", None)
    if not file:
        raise ConfigError(f"run_main_block: {module.__name__} has no source file.")
    tree = ast.parse(Path(file).read_text(), filename=file)
    blocks = [
        node
        for node in tree.body
        if isinstance(node, ast.If)
        and isinstance(node.test, ast.Compare)
        and isinstance(node.test.left, ast.Name)
        and node.test.left.id == "__name__"
        and any(isinstance(c, ast.Constant) and c.value == "__main__" for c in node.test.comparators)
    ]
    if len(blocks) != 1:
        raise ConfigError(
            f'run_main_block: expected one `if __name__ == "__main__":` block in {file}, found '
            f"{len(blocks)}; call the host's training function yourself (docs/integration)."
        )
    code = compile(ast.Module(body=blocks[0].body, type_ignores=[]), file, "exec")
    exec(code, vars(module))  # noqa: S102 - the host's own __main__ code, from the user's checkout


@contextlib.contextmanager
def _in_host(folder: Path, argv: Sequence[str], script: str) -> Iterator[None]:
    cwd, path, old_argv = os.getcwd(), list(sys.path), list(sys.argv)
    os.chdir(folder)
    sys.path.insert(0, str(folder))
    sys.argv = [str(folder / script), *argv]
    try:
        yield
    finally:
        os.chdir(cwd)
        sys.path[:] = path
        sys.argv = old_argv


def _install(kind: HostKind, regularizer: Any, start_iteration: int | None, targets: dict[str, str]) -> Any:
    module = importlib.import_module(f"v2g.adapters.{kind.adapter}")
    found = {
        role: _attr(target)
        for role, target in targets.items()
        if role not in ("camera_info", "host_camera", "train_method")
    }
    names = {k: v.rpartition(":")[2].rpartition(".")[2] for k, v in targets.items()}
    if kind.adapter == "viewcrafter":
        return module.install(
            regularizer,
            train_module=found["train_module"],
            wrapper_cls=found["wrapper_cls"],
            training=names["training"],
            render_name=names["render"],
            start_iteration=start_iteration,
        )
    return module.install(
        regularizer,
        train_module=found["train_module"],
        outpaint_base=found["outpaint_base"],
        regset=found["regset"],
        trainer=names["trainer"],
        train_method=names["train_method"],
        render_name=names["render"],
        start_iteration=start_iteration,
    )


def launch(
    kind: str,
    host_args: Sequence[str],
    *,
    host_dir: str | os.PathLike[str] = ".",
    regularizer: Any = None,
    start_iteration: int | None = None,
    targets: dict[str, str] | None = None,
) -> Any:
    """Runs the host's training script with V2G installed; returns the (uninstalled) adapter.

    Args:
        kind: ``genfusion``, ``gsfixer`` or ``guidedvd``.
        host_args: the host's command-line arguments.
        host_dir: the host checkout (its root or the training module's folder).
        regularizer: a :class:`v2g.V2GRegularizer`; default one with the paper's numbers and the DIS teacher.
        start_iteration: V2G's start (default: the host's pseudo-view start from its arguments).
        targets: overrides of where the patch points live (as ``v2g check-host --target``).
    """
    spec = HOSTS.get(kind)
    if spec is None:
        raise ConfigError(f"launch: unknown kind {kind!r}; expected one of {sorted(HOSTS)}.", actual=kind)
    folder = _host_dir(spec, Path(host_dir).expanduser().resolve())
    wanted = {**spec.targets, **(targets or {})}
    script = wanted["train_module"].replace(".", "/") + ".py"
    with _in_host(folder, host_args, script):
        if regularizer is None:
            import v2g

            regularizer = v2g.V2GRegularizer()
        adapter = _install(spec, regularizer, start_iteration, wanted)
        try:
            run_main_block(importlib.import_module(wanted["train_module"]))
        finally:
            adapter.uninstall()
    return adapter


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m v2g.adapters.launch KIND [--host-dir DIR] [--lambda-v2g X] [--start-iteration N] -- ARGS``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ours, host = (argv[: argv.index("--")], argv[argv.index("--") + 1 :]) if "--" in argv else (argv, [])
    parser = argparse.ArgumentParser(
        prog="python -m v2g.adapters.launch",
        description="run a host's training script with V2G (arguments after -- go to the host)",
    )
    parser.add_argument("kind", choices=sorted(HOSTS))
    parser.add_argument("--host-dir", default=".", help="the host checkout (default: the working folder)")
    parser.add_argument("--lambda-v2g", type=float, default=None, help="V2G weight (default: the paper's)")
    parser.add_argument(
        "--start-iteration",
        type=int,
        default=None,
        help="V2G starts after this iteration (default: the host's pseudo-view start)",
    )
    args = parser.parse_args(ours)
    import v2g

    config = v2g.V2GConfig() if args.lambda_v2g is None else v2g.V2GConfig(lambda_v2g=args.lambda_v2g)
    try:
        launch(
            args.kind,
            host,
            host_dir=args.host_dir,
            regularizer=v2g.V2GRegularizer(config),
            start_iteration=args.start_iteration,
        )
    except ConfigError as e:
        print(f"v2g launch: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
