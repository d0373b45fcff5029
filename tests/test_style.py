"""The house rules a reader relies on: every flag documented, no script importing another."""

import ast
import functools
import importlib.util
import itertools
import os
import re
import shlex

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


# every page of docs/, its results folders' included (docs/results/<suite>/README.md and report.md)
PAGES = ["README.md"] + sorted(os.path.relpath(os.path.join(d, f), ROOT)
                                for d, _, files in os.walk(os.path.join(ROOT, "docs")) for f in files
                                if f.endswith(".md"))


def prose(text):
    """A page without its code: fenced blocks and inline code spans hold no links."""
    text = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
    return re.sub(r"`[^`\n]*`", "", text)


def anchors(text):
    """The anchors GitHub gives a page's headings: lower case, punctuation dropped, spaces to hyphens, -1 on repeats."""
    seen, out = {}, set()
    for line in re.sub(r"^```.*?^```", "", text, flags=re.S | re.M).splitlines():
        heading = re.match(r"#{1,6} (.+)", line)
        if heading:
            slug = re.sub(r"[^\w\- ]", "", heading.group(1).strip().lower()).replace(" ", "-")
            out.add(f"{slug}-{seen[slug]}" if slug in seen else slug)
            seen[slug] = seen.get(slug, 0) + 1
    return out


def links(page):
    """The relative links and images of a page, as (target file relative to ROOT, anchor or None)."""
    for target in re.findall(r"\]\(([^)\s]+)\)", prose(open(os.path.join(ROOT, page)).read())):
        if re.match(r"[a-z]+:", target):  # a URL
            continue
        path, _, anchor = target.partition("#")
        path = os.path.normpath(os.path.join(os.path.dirname(page), path)) if path else page
        yield target, path, anchor or None


@pytest.mark.parametrize("page", PAGES)
def test_relative_links_resolve(page):
    """Every relative link of the README and docs/ names a file that exists, and a heading of it for an anchor."""
    broken = []
    for target, path, anchor in links(page):
        if not os.path.exists(os.path.join(ROOT, path)):
            broken.append(target)
        elif anchor and (not path.endswith(".md") or anchor not in anchors(open(os.path.join(ROOT, path)).read())):
            broken.append(target)
    assert not broken, f"{page} links to what is not there: {broken}"


def test_every_docs_page_is_reached_from_the_readme():
    reached, todo = set(), ["README.md"]
    while todo:
        page = todo.pop()
        if page not in reached and os.path.exists(os.path.join(ROOT, page)):
            reached.add(page)
            todo += [path for _, path, _ in links(page) if path.endswith(".md")]
    assert not set(PAGES) - reached, f"no link leads from README.md to {sorted(set(PAGES) - reached)}"


@functools.cache  # every page's two checks read every script's flags: parsed once a worker
def script_flags(path):
    """The flags tyro makes of a script's Args: --field-name, and --no-field-name for a bool (a frozenset)."""
    tree = ast.parse(open(os.path.join(ROOT, path)).read())
    (args,) = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Args"]
    flags = {"--help"}
    for node in args.body:
        if isinstance(node, ast.AnnAssign):
            name = node.target.id.replace("_", "-")
            is_bool = re.match(r"(Annotated\[)?bool\b", ast.unparse(node.annotation))  # `--no-autotune` too
            flags |= {f"--{name}", f"--no-{name}"} if is_bool else {f"--{name}"}
    return frozenset(flags)


@functools.cache
def load_suites():
    """benchmark/suites.py, plain data: the suites and methods a command may name."""
    spec = importlib.util.spec_from_file_location("suites", os.path.join(ROOT, "benchmark", "suites.py"))
    suites = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(suites)
    return suites


def documented_commands(page):
    """Every `python <script>` command of a page: in its code blocks, and in inline code."""
    text = open(os.path.join(ROOT, page)).read()
    lines = re.findall(r"`([^`\n]+)`", re.sub(r"^```.*?^```", "", text, flags=re.S | re.M))
    for block in re.findall(r"^```.*?^```", text, flags=re.S | re.M):
        lines += block.splitlines()
    lines += [line for line in text.splitlines() if line.startswith("    ")]
    for line in lines:
        for command in re.split(r"&&|;", line):
            if re.match(r"python3? \S+\.py", command.strip()):  # `[--no-ofe]`: an optional flag
                words = shlex.split(command.replace("[", " ").replace("]", " "), comments=True)
                yield command.strip(), words[1], words[2:]


@pytest.mark.parametrize("page", PAGES)
def test_documented_commands_name_real_scripts_flags_and_suites(page):
    """A command of the README or docs/ runs a script that exists, with flags its Args has (after run.py's `--`,
    flags of the scripts it runs), and suites and methods that benchmark/suites.py defines."""
    suites = load_suites()
    rl_flags = set().union(*(script_flags(s) for s in ("sac_ofe.py", "td3_ofe.py", "ppo_ofe.py", "ml_sac.py")))
    wrong = []
    for command, script, words in documented_commands(page):
        if not os.path.exists(os.path.join(ROOT, script)):
            wrong.append(f"{command}: no {script}")
            continue
        own, passed = (words[:words.index("--")], words[words.index("--") + 1:]) if "--" in words else (words, [])
        flags = script_flags(script)
        wrong += [f"{command}: {w}" for w in own if w.startswith("--") and w.split("=")[0] not in flags]
        wrong += [f"{command}: {w}" for w in passed if w.startswith("--") and w.split("=")[0] not in rl_flags]
        for i, w in enumerate(own[:-1]):
            if w == "--suite" and own[i + 1] not in suites.SUITES and not own[i + 1].startswith("<"):  # <suite>
                wrong.append(f"{command}: no suite {own[i + 1]}")
            if w == "--methods":
                names = list(itertools.takewhile(lambda m: not m.startswith("-"), own[i + 1:]))
                wrong += [f"{command}: no method {m}" for m in names if m not in suites.METHODS]
    assert not wrong, f"{page} documents commands that no longer hold: {wrong}"


PROJECT_SCRIPTS = ["sac_ofe.py", "td3_ofe.py", "ppo_ofe.py", "ml_sac.py", "arch_search.py", "evaluate.py",
                   "benchmark/run.py", "benchmark/report.py", "benchmark/throughput.py", "benchmark/update_stats.py",
                   "benchmark/sb3_check.py"]
NOT_A_FLAG = {"--cudagraphs"}  # named in docs/speed.md as not implemented


@pytest.mark.parametrize("page", PAGES)
def test_every_flag_named_in_the_docs_exists(page):
    """A flag in the prose or tables (`--ofe-layers`), not only in commands, is some script's: a renamed flag
    leaves no page behind."""
    known = set().union(*(script_flags(s) for s in PROJECT_SCRIPTS)) | NOT_A_FLAG
    named = {f for span in re.findall(r"`([^`\n]+)`", open(os.path.join(ROOT, page)).read())
             for f in re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*[a-z0-9](?![\w*-])", span)}
    assert not named - known, f"{page} names flags no script has: {sorted(named - known)}"


def test_the_shared_flags_table_holds_for_every_rl_script():
    """docs/reference.md's table of shared flags: each is a flag of SAC, TD3 and PPO, and of ML-SAC unless it is
    about the OFENet (ML-SAC has its model network instead)."""
    text = open(os.path.join(ROOT, "docs", "reference.md")).read()
    table = text.split("## Flags every RL script shares")[1].split("\n\n")[1].splitlines()[2:]
    flags = {f for row in table for f in re.findall(r"--[a-z][a-z0-9-]*", row.split("|")[1])}
    ofenet = {f for f in flags if f.startswith(("--ofe-", "--no-ofe", "--no-aux", "--no-bn", "--freeze-ofe",
                                                "--same-params"))}
    assert len(flags) > 20 and {"--env-id", "--ofe-layers", "--resume"} <= flags
    for script in ("sac_ofe.py", "td3_ofe.py", "ppo_ofe.py", "ml_sac.py"):
        missing = flags - script_flags(script) - (ofenet if script == "ml_sac.py" else set())
        assert not missing, f"docs/reference.md lists {sorted(missing)} as shared, {script} has no such flag"


def numbers(text):
    return set(re.findall(r"\d[\d.,]*\d|\d", text))


def test_the_headline_table_says_what_its_pages_say():
    """Each row of the README's table of results carries figures from the page it links: a number in the row
    that its suite's page does not hold is a copy that drifted."""
    text = open(os.path.join(ROOT, "README.md")).read()
    table = [line for line in text.split("## Results: does OFENet help?")[1].split("\n## ")[0].splitlines()
             if line.startswith("| ") and "](docs/" in line]
    assert len(table) >= 8
    drifted = []
    for row in table:
        (page,) = re.findall(r"\]\((docs/[^)]+\.md)\)", row)
        figures = numbers(re.sub(r"\[[^\]]*\]\([^)]*\)", "", row))  # the link aside
        missing = figures - numbers(open(os.path.join(ROOT, page)).read())
        drifted += [f"{'|'.join(row.split('|')[1:3])}: {sorted(missing)} not in {page}"] if missing else []
    assert not drifted, f"the README's results table drifted from its pages: {drifted}"


def test_the_harness_page_lists_every_suite():
    """docs/harness.md's table of suites has one row per suite of benchmark/suites.py, and no other."""
    suites = load_suites()
    text = open(os.path.join(ROOT, "docs", "harness.md")).read()
    rows = re.findall(r"^\| `([a-z0-9-]+)` \|", text.split("| suite | runs |")[1].split("\n\n")[0], flags=re.M)
    assert sorted(rows) == sorted(suites.SUITES), f"docs/harness.md lists {rows}, suites.py has {list(suites.SUITES)}"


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


def test_docs_top_level_holds_pages_only_and_its_index_lists_every_page():
    """docs/ (issue 59): pages at the top, each suite's generated files in docs/results/<suite>/; docs/README.md links
    every page once (the generated report.md files are reached from their suites' pages)."""
    top = os.listdir(os.path.join(ROOT, "docs"))
    assert not [f for f in top if os.path.isfile(os.path.join(ROOT, "docs", f)) and not f.endswith(".md")], top
    indexed = [path for _, path, _ in links("docs/README.md")]
    pages = [p for p in PAGES if p.startswith("docs/") and p != "docs/README.md" and not p.endswith("/report.md")]
    assert sorted(set(indexed) & set(pages)) == sorted(pages), f"docs/README.md misses {set(pages) - set(indexed)}"
    assert "](docs/README.md)" in open(os.path.join(ROOT, "README.md")).read()
