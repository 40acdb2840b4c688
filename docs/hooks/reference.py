"""MkDocs hook: the API and CLI reference pages, generated at build time from the code.

``<!-- api-reference -->`` in a page becomes one mkdocstrings block per public name of ``cpjax``
(``cpjax._PUBLIC``: name -> home module); ``<!-- cli-reference -->`` becomes ``cpjax --help`` and
every verb's ``--help`` text, from the parsers ``cpjax.cli.VERBS`` points to.  Runs in every build,
the strict one in CI included, so neither page can drift from the code.
"""

from __future__ import annotations

import contextlib
import io
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def _help(argv: list[str]) -> str:
    from cpjax import cli

    out, argv0 = io.StringIO(), sys.argv[0]
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        try:
            cli.main(argv)
        except SystemExit as e:
            if e.code not in (0, None):
                raise RuntimeError(f"cpjax {' '.join(argv)} exited with {e.code}") from e
        finally:
            sys.argv[0] = argv0  # cli.main names the verb there
    text = out.getvalue().strip()
    if not text:
        raise RuntimeError(f"cpjax {' '.join(argv)} printed no help")
    return text


def cli_reference() -> str:
    from cpjax import cli

    parts = ["## `cpjax`", "", "```text", _help(["--help"]), "```", ""]
    for verb, (module, function, summary) in cli.VERBS.items():
        parts += [f"## `cpjax {verb}`", "", f"{summary} (`{module}.{function}`).", "",
                  "```text", _help([verb, "--help"]), "```", ""]
    return "\n".join(parts)


def api_reference() -> str:
    import cpjax

    by_module: dict[str, list[str]] = {}
    for name, module in cpjax._PUBLIC.items():
        by_module.setdefault(module, []).append(name)
    parts = []
    for module, names in by_module.items():
        parts += [f"## `{module}`", ""]
        parts += [f"::: {module}.{name}\n" for name in names]
    return "\n".join(parts)


def on_page_markdown(markdown: str, page, config, files) -> str:
    if "<!-- cli-reference -->" in markdown:
        markdown = markdown.replace("<!-- cli-reference -->", cli_reference())
    if "<!-- api-reference -->" in markdown:
        markdown = markdown.replace("<!-- api-reference -->", api_reference())
    return markdown


def on_files(files, config):
    """The committed plots under ``results/`` join the site as ``assets/results/...`` (pages show them)."""
    from mkdocs.structure.files import File

    for png in sorted((ROOT / "results").rglob("*.png")):
        rel = png.relative_to(ROOT).as_posix()
        files.append(File.generated(config, f"assets/{rel}", abs_src_path=str(png)))
    return files
