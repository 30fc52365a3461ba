"""The generated reference of the configuration keys."""

import subprocess
import sys

from apac.config.docs import DOC_PATH, schema_markdown


def test_docs_config_md_is_generated_from_the_schema():
    """docs/config.md is what ``python -m apac.config`` writes (regenerate it when stale)."""
    committed = DOC_PATH.read_text()
    assert committed == schema_markdown(), "docs/config.md is stale: run python -m apac.config"


def test_python_m_apac_config_writes_the_reference(tmp_path, monkeypatch):
    """``python -m apac.config`` runs the generator (here on a copy of the tree's file)."""
    r = subprocess.run([sys.executable, "-c", "import runpy, sys; import apac.config.docs as d; "
                        f"d.DOC_PATH = __import__('pathlib').Path({str(tmp_path / 'c.md')!r}); "
                        "runpy.run_module('apac.config', run_name='__main__')"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "c.md").read_text() == schema_markdown()
