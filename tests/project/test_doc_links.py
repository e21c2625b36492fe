"""Every file the documentation names exists: the links and pictures of each markdown page,
and the repository paths it quotes (in backticks or in a command), so a page cannot point
at a config, script or checkpoint that moved or was removed."""

import re

import pytest

from sepn_drake.config import REPO_ROOT as REPO

PAGES = sorted([REPO / "README.md", *REPO.glob("docs/*.md"), *REPO.glob("studies/**/*.md"),
                REPO / "models" / "checkpoints" / "README.md"])
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
# a quoted repository path: one of the top folders, then a file or folder name; globs,
# shell variables and placeholders (<name>, {a,b}) name no one file, so they are left out.
# A study's page may also name its own files from its folder (`configs/x.yaml`).
REPO_PATH = re.compile(r"(?<![\w./-])((?:configs|diagrams|docs|examples|models|scripts|"
                       r"sepn_drake|studies|tests)/[\w./-]*[\w/])(?![\w*<>${}/.-])")


def _named_paths(text):
    for target in LINK.findall(text):
        if not re.match(r"^[a-z]+:", target) and not target.startswith("#"):
            yield "link", target.split("#")[0]
    for quoted in re.findall(r"`([^`\n]+)`", text) + re.findall(r"```[a-z]*\n(.*?)```",
                                                                   text, re.S):
        for path in REPO_PATH.findall(quoted):
            yield "path", path


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_every_file_a_page_names_exists(page):
    missing = []
    for kind, target in _named_paths(page.read_text()):
        bases = [page.parent] if kind == "link" else [REPO, page.parent]
        if target and not any((base / target).exists() for base in bases):
            missing.append(target)
    assert not missing, f"{page.relative_to(REPO)} names files that do not exist: {missing}"


def test_nothing_cites_files_outside_the_repository():
    """A user's clone has only the repository: no page, module, script or config may send
    its reader to the notes in a shared folder beside it."""
    outside = re.compile(r"\.\./shared\b|(?<![\w/.])shared/note[s]\b")  # not matching itself
    files = [p for top in ("README.md", "docs", "sepn_drake", "scripts", "examples",
                           "studies", "tests", "configs", "diagrams", "models", ".ci")
             for p in ([REPO / top] if (REPO / top).is_file() else (REPO / top).rglob("*"))
             if p.is_file() and p.suffix in {".md", ".py", ".yaml", ".sh", ".toml", ""}]
    citing = [str(p.relative_to(REPO)) for p in files
              if outside.search(p.read_text(errors="ignore"))]
    assert not citing, f"these cite files outside the repository: {citing}"
