"""The README's scene table documents every key the schema accepts."""

from pathlib import Path

from solver.scene import SCHEMA

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def test_readme_documents_every_scene_key():
    missing = [path for path in SCHEMA
               if f"`{path}`" not in README and f".{path.rsplit('.', 1)[-1]}`" not in README]
    assert not missing, f"README's scene table lacks {missing}"
