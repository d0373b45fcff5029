"""The house rules a reader relies on: every flag documented, no script importing another."""

import ast
import os
import re

import pytest
from conftest import ROOT

SCRIPTS = ["sac_ofe.py", "td3_ofe.py", "ppo_ofe.py", "ml_sac.py", "arch_search.py", "benchmark/run.py",
           "benchmark/throughput.py"]


@pytest.mark.parametrize("path", SCRIPTS)
def test_every_args_field_has_a_docstring(path):
    tree = ast.parse(open(os.path.join(ROOT, path)).read())
    (args,) = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Args"]
    body = args.body
    fields = [i for i, n in enumerate(body) if isinstance(n, ast.AnnAssign)]
    missing = [body[i].target.id for i in fields if not (i + 1 < len(body) and isinstance(body[i + 1], ast.Expr)
                                                        and isinstance(body[i + 1].value, ast.Constant))]
    assert fields and not missing, f"{path}: no docstring under {missing}"


def local_imports(path):
    tree = ast.parse(open(os.path.join(ROOT, path)).read())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    local = {p[:-3] for p in os.listdir(ROOT) if p.endswith(".py")} | {"benchmark", "tests", "ofenet"}
    return imported & local


@pytest.mark.parametrize("path", SCRIPTS[:5])
def test_scripts_import_no_other_script(path):
    """A script imports the shared plumbing module and nothing else of this project."""
    assert local_imports(path) == {"run_utils"}, f"{path} imports {local_imports(path)}"


def test_the_shared_module_imports_no_script():
    assert local_imports("run_utils.py") == set()


def test_readme_commands_are_the_ones_ci_runs():
    """The README's first lines give two set-up commands; CI must run exactly the second (the tests)."""
    lines = open(os.path.join(ROOT, "README.md")).read().splitlines()
    commands = [line.strip() for line in lines[:6] if line.startswith("    ")]
    assert len(commands) == 2, f"README's first lines should hold two indented commands, found {commands}"
    install, test = commands
    ci = [line.strip() for line in open(os.path.join(ROOT, ".ci", "run")).read().splitlines()]
    assert test in ci, f".ci/run does not run the README's test command {test!r}"
    assert "pip install torch==2.13.0" in install and 'pip install -e ".[dev]"' in install
    assert any("pip install --quiet torch==2.13.0" in line for line in ci)


def test_readme_links_resolve():
    text = open(os.path.join(ROOT, "README.md")).read()
    targets = re.findall(r"\]\(([^)#:]+)\)", text)  # relative links and images, not URLs
    missing = [t for t in targets if not os.path.exists(os.path.join(ROOT, t))]
    assert targets and not missing, f"README links to missing files: {missing}"


@pytest.mark.parametrize("path", SCRIPTS)
def test_a_flag_that_defaults_to_on_describes_its_no_flag(path):
    """tyro shows a bool that defaults to True as --no-<name> only: its help must say what that flag does."""
    tree = ast.parse(open(os.path.join(ROOT, path)).read())
    (args,) = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Args"]
    for i, node in enumerate(args.body):
        if isinstance(node, ast.AnnAssign) and ast.unparse(node.annotation).startswith(("bool", "Annotated[bool")) and \
                isinstance(node.value, ast.Constant) and node.value.value is True:
            flag = "--no-" + node.target.id.replace("_", "-")
            assert args.body[i + 1].value.value.startswith(flag), f"{path}: the help of {flag}"
