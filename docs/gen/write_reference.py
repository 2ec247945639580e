"""mkdocs-gen-files script: writes the generated reference pages into the site being built.

The Markdown comes from the pure functions of ``reference.py`` beside this file (which
``tests/test_docs.py`` also calls); nothing is written into the source tree.
"""

import importlib.util
import sys
from pathlib import Path

import mkdocs_gen_files

_spec = importlib.util.spec_from_file_location("pumpdiag_docs_reference", Path(__file__).with_name("reference.py"))
reference = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = reference          # dataclasses look their module up there
_spec.loader.exec_module(reference)

PAGES = {
    "reference/cli.md": reference.cli_reference,
    "reference/config-keys.md": reference.config_reference,
}

for page, generate in PAGES.items():
    with mkdocs_gen_files.open(page, "w") as out:
        out.write(generate())
    mkdocs_gen_files.set_edit_path(page, "gen/reference.py")
