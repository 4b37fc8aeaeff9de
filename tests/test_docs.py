"""The documents point at what exists: every repository path and relative link in the README,
RESULTS, BENCHMARKS and the notes names a file or folder of the checkout, and every agent option
they pass is a field of the modular agents' config."""

from __future__ import annotations

import ast
import itertools
import pathlib
import re

REPO = pathlib.Path(__file__).resolve().parent.parent
DOCUMENTS = [REPO / "README.md", REPO / "RESULTS.md", REPO / "BENCHMARKS.md",
             *sorted((REPO / "docs" / "notes").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")
# A path of the repository in the text (backticked or not); `<run>`-style placeholders are skipped.
REPO_PATH = re.compile(r"(?<![\w/.])((?:docs|experiments|ecl_jax|tests|notebooks)/[\w./{},*<>-]*)")
AGENT_OPTION = re.compile(r"--agent-(?:reference-)?option[= ]+([a-z_]+)=")


def _expand_braces(path: str) -> list[str]:
    """``a/{b,c}/d`` -> ``[a/b/d, a/c/d]``, as the shell writes a set of folders."""
    match = re.search(r"\{([^{}]*)\}", path)
    if not match:
        return [path]
    return list(itertools.chain.from_iterable(
        _expand_braces(path[:match.start()] + alternative + path[match.end():]) for alternative in match.group(1).split(",")))


def _exists(path: pathlib.Path) -> bool:
    if any(c in path.name for c in "*?"):
        return any(path.parent.glob(path.name))
    return path.exists()


def test_the_notes_exist():
    assert (REPO / "docs" / "notes" / "README.md").exists()
    assert len(DOCUMENTS) > 4


def test_every_relative_link_and_repository_path_exists():
    missing = []
    for document in DOCUMENTS:
        text = document.read_text()
        for match in LINK.finditer(text):
            target = match.group(1).split("#")[0]
            if target and not re.match(r"[a-z]+://", target) and not (document.parent / target).exists():
                missing.append(f"{document.relative_to(REPO)}: link {target}")
        for match in REPO_PATH.finditer(text):
            if text[max(0, match.start() - 2):match.start()] == "](":
                continue  # a link, checked above relative to its document
            raw = match.group(1).rstrip(".,;:")
            if "<" in raw:
                continue
            missing += [f"{document.relative_to(REPO)}: path {path}" for path in _expand_braces(raw)
                        if not _exists(REPO / path)]
    assert not missing, "\n".join(missing)


def _modular_config_fields() -> set[str]:
    tree = ast.parse((REPO / "ecl_jax" / "agents" / "modular.py").read_text())
    config = next(node for node in ast.walk(tree) if isinstance(node, ast.ClassDef) and node.name == "ModularConfig")
    return {node.target.id for node in config.body if isinstance(node, ast.AnnAssign)}


def _agent_keyword_options() -> set[str]:
    """The keyword parameters of the learned agents' registry functions (``explorer``, ``ecl``)."""
    options = set()
    for path, name in (("explorer/agent.py", "explorer_agent"), ("discriminator/agent.py", "ecl_agent")):
        tree = ast.parse((REPO / "ecl_jax" / path).read_text())
        function = next(node for node in ast.walk(tree) if isinstance(node, ast.FunctionDef) and node.name == name)
        options |= {arg.arg for arg in function.args.args[1:]}
    return options


def test_every_agent_option_in_the_documents_is_a_config_field():
    fields = _modular_config_fields() | _agent_keyword_options()
    assert {"approach_shape", "verify_goal_pixels", "remember_stalls", "checkpoint", "use_recog3d"} <= fields
    unknown = sorted({f"{document.relative_to(REPO)}: {key}" for document in DOCUMENTS
                      for key in AGENT_OPTION.findall(document.read_text()) if key not in fields})
    assert not unknown, unknown
