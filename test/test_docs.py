"""README and docs/: links stay inside the repository, cited tests exist, commands parse, pages stay short."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / 'README.md', *sorted((ROOT / 'docs').glob('*.md'))]
LINK = re.compile(r'\]\(([^)\s]+)\)')


def _links(path: Path) -> list[str]:
    text = re.sub(r'```.*?```', '', path.read_text(), flags=re.S)  # not inside code blocks
    return [m.group(1) for m in LINK.finditer(text)]


def _anchors(path: Path) -> set[str]:
    """Return the anchors GitHub gives the headings of ``path`` (lower case, no punctuation, - for spaces)."""
    text = re.sub(r'```.*?```', '', path.read_text(), flags=re.S)
    return {re.sub(r'[^\w\- ]', '', h.strip().lower()).replace(' ', '-')
            for h in re.findall(r'^#+ (.*)$', text, flags=re.M)}


@pytest.mark.parametrize('doc', DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves_inside_the_repository(doc):
    """Each relative link names a file of the repository, and a heading of it where it names one."""
    for link in _links(doc):
        if re.match(r'[a-z]+:', link):  # http:, https:, mailto:
            continue
        path, _, anchor = link.partition('#')
        target = (doc.parent / path).resolve() if path else doc
        assert target.is_relative_to(ROOT), f'{doc.name}: {link} leaves the repository'
        assert target.exists(), f'{doc.name}: {link} does not exist'
        if anchor and target.suffix == '.md':
            assert anchor in _anchors(target), f'{doc.name}: {link}: no such heading in {target.name}'


def test_the_readme_maps_every_doc():
    """The table of documentation in README.md links every page of docs/."""
    readme = (ROOT / 'README.md').read_text()
    missing = [p.name for p in DOCS[1:] if f'(docs/{p.name})' not in readme]
    assert not missing, f'README.md does not link {missing}'


def test_the_parameter_doc_is_the_parameter_table():
    """docs/parameters.md is what the parameter table prints."""
    from uaman_config.params import PARAMETERS_DOC_HEAD, markdown_table
    doc = (ROOT / 'docs' / 'parameters.md').read_text()
    assert doc == PARAMETERS_DOC_HEAD + markdown_table(), \
        'docs/parameters.md is stale: python -m uaman_config.params > docs/parameters.md'


MAX_LINES = 250
HISTORY = re.compile(r'earlier VM|this VM|later session|latest round|issue [0-9]+', re.I)
NOT_RUN = re.compile(r'<!-- not run: \S.*-->')
CHECKED = ('uaman ', 'bash scripts/', 'python bench/')
CITED = re.compile(r'(?:test/)?\b(test_\w+)\.py::(test_\w+)|\b(test_\w+)(\.py)?\b')


def _test_names() -> tuple[dict[str, set[str]], set[str]]:
    """Return the test functions by file stem (parsed with ast, not collected), and the stems."""
    import ast
    funcs: dict[str, set[str]] = {}
    for path in sorted((ROOT / 'test').rglob('test_*.py')):
        tree = ast.parse(path.read_text())
        funcs[path.stem] = {n.name for n in ast.walk(tree)
                            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
                            and n.name.startswith('test_')}
    return funcs, set(funcs)


def _code_blocks(path: Path) -> list[tuple[int, list[str], bool]]:
    """Return (first line number, lines, marked not runnable) of every fenced or indented code block."""
    lines = path.read_text().splitlines()
    blocks: list[tuple[int, list[str], bool]] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        previous = next((s for s in reversed(lines[:i]) if s.strip()), '')
        marked = bool(NOT_RUN.search(previous))
        if line.lstrip().startswith('```'):
            end = next(j for j in range(i + 1, len(lines)) if lines[j].lstrip().startswith('```'))
            blocks.append((i + 1, lines[i + 1:end], marked))
            i = end + 1
        elif line.startswith('    ') and line.strip() and (i == 0 or not lines[i - 1].strip()):
            end = i
            while end < len(lines) and (lines[end].startswith('    ') or not lines[end].strip()):
                end += 1
            blocks.append((i + 1, [s[4:] for s in lines[i:end]], marked))
            i = end
        else:
            i += 1
    return blocks


def _commands(block: list[str]) -> list[str]:
    """Return the lines of a block that start with a checked command (continuations joined).

    In a block with ``$ `` prompts only the prompted lines are commands (the rest is their output).
    """
    prompted = any(s.lstrip().startswith('$ ') for s in block)
    commands, i = [], 0
    while i < len(block):
        line = block[i].strip()
        if prompted and not line.startswith('$ '):
            i += 1
            continue
        line = line.removeprefix('$ ')
        while line.endswith('\\') and i + 1 < len(block):
            i += 1
            line = line[:-1] + ' ' + block[i].strip()
        if line.startswith(CHECKED):
            commands.append(line)
        i += 1
    return commands


def _synopsis_error(command: str) -> str | None:
    """Why a usage synopsis (``uaman run CONFIG [--mode M] ...``) is wrong: a command or option it lacks."""
    from uaman_tools.cli import build_parser
    words = command.split()
    commands = build_parser()._subparsers._group_actions[0].choices  # type: ignore[union-attr]
    if words[1] not in commands:
        return f'no command {words[1]!r}'
    unknown = [o for o in re.findall(r'(?<![\w-])--?[a-z][\w-]*', command)
               if o not in commands[words[1]]._option_string_actions]
    return f'uaman {words[1]} has no option {unknown}' if unknown else None


def _command_error(command: str) -> str | None:
    """Why ``command`` would not run here (None: it parses, or the file it names exists)."""
    import contextlib
    import io
    import shlex
    if command.startswith('uaman ') and '[' in command:
        return _synopsis_error(command)
    argv = shlex.split(command, comments=True)
    for k, word in enumerate(argv):  # the first command of a pipe or a list
        if word in ('|', '||', '&&', ';', '&', '>', '2>'):
            argv = argv[:k]
            break
    tail: list[str] = []
    if argv[:2] == ['uaman', 'conform'] and '--' in argv:  # as uaman's main: the controller's command
        argv, tail = argv[:argv.index('--')], argv[argv.index('--') + 1:]
    missing = [w for w in argv + tail
               if re.match(r'(config|bench|scripts|docs|launch|examples)/', w) and not (ROOT / w).exists()]
    if missing:
        return f'{missing} do not exist'
    if argv[0] != 'uaman':
        return None  # bash scripts/X.sh, python bench/X.py: the file exists (above)
    from uaman_tools.cli import build_parser
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            build_parser().parse_args(argv[1:])
    except SystemExit as exc:
        return None if exc.code == 0 else err.getvalue().strip().splitlines()[-1]
    return None


def test_every_cited_test_exists():
    """Each test (test_file.py::test_name, test_name) or test file the README and docs name is in test/."""
    funcs, modules = _test_names()
    every = set().union(*funcs.values())
    missing = []
    for doc in DOCS:
        for m in CITED.finditer(doc.read_text()):
            module, func, name, py = m.groups()
            if module is not None:
                ok = module in modules and func in funcs[module]
            elif py:
                ok = name in modules
            else:
                ok = name in every or name in modules
            if not ok:
                missing.append(f'{doc.name}: {m.group(0)}')
    assert not missing, f'cited but not in test/: {missing}'


def test_every_command_runs_or_is_marked_not_runnable_here():
    """Each ``uaman``, ``bash scripts/``, ``python bench/`` line of a code block parses or names a file here.

    ``uaman`` lines are parsed by the command's own parser (not run); a block
    that cannot run here is marked by a ``<!-- not run: reason -->`` line
    before it (docs/tests.md).
    """
    failures = []
    for doc in DOCS:
        for line, block, marked in _code_blocks(doc):
            if marked:
                continue
            for command in _commands(block):
                error = _command_error(command)
                if error:
                    failures.append(f'{doc.relative_to(ROOT)}:{line}: {command!r}: {error}')
    assert not failures, '\n'.join(failures)


def test_the_command_check_finds_commands_and_refuses_bad_ones(tmp_path):
    """The checker sees indented and fenced blocks and the marker, and refuses a wrong option or file."""
    doc = tmp_path / 'x.md'
    doc.write_text('text\n\n    uaman simulate config/acrobot.yaml --out runs/x   # note\n\n'
                   '<!-- not run: needs a cluster -->\n```\nuaman basin C --scheduler tcp://h:1\n```\n')
    (first, block, marked), (_, fenced, marked2) = _code_blocks(doc)
    assert (first, marked, marked2) == (3, False, True)
    assert _commands(block) == ['uaman simulate config/acrobot.yaml --out runs/x   # note']
    assert _commands(fenced) == ['uaman basin C --scheduler tcp://h:1']
    assert _command_error(_commands(block)[0]) is None
    assert 'unrecognized arguments' in _command_error('uaman simulate config/acrobot.yaml --out x --fast')
    assert 'required' in _command_error('uaman simulate config/acrobot.yaml')
    assert 'do not exist' in _command_error('uaman simulate config/nothing.yaml --out x')
    assert 'do not exist' in _command_error('python bench/bench_nothing.py --load 2')
    assert _command_error('bash scripts/test.sh -q') is None
    assert _command_error('uaman conform config/acrobot.yaml -- python3 examples/pd_controller.py') is None
    missing = _command_error('uaman conform config/acrobot.yaml -- python3 examples/nothing.py')
    assert 'do not exist' in missing
    assert _command_error('uaman run CONFIG [--mode lockstep|realtime] [--duration S]') is None
    assert 'no option' in _command_error('uaman run CONFIG [--mode M] [--fast]')
    assert 'no command' in _command_error('uaman walk CONFIG [--mode M]')
    prompted = ['$ uaman analyze B --quiet', 'uaman plant', '$ ros2 node list']
    assert _commands(prompted) == ['uaman analyze B --quiet']


@pytest.mark.parametrize('doc', DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_page_is_longer_than_250_lines(doc):
    """A page a user reads through: at most 250 lines."""
    n = len(doc.read_text().splitlines())
    assert n <= MAX_LINES, f'{doc.name}: {n} lines (at most {MAX_LINES}; history goes to CHANGELOG.rst)'


@pytest.mark.parametrize('doc', DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_page_tells_where_or_when_a_figure_was_found(doc):
    """No words on which machine, session, round or issue a figure came from (history: CHANGELOG.rst)."""
    hits = [f'{doc.name}:{n}: {line.strip()}' for n, line in enumerate(doc.read_text().splitlines(), 1)
            if HISTORY.search(line)]
    assert not hits, '\n'.join(hits)


def test_anchors_are_the_ones_github_makes(tmp_path):
    """Headings become GitHub's anchors; one inside a code block is none."""
    doc = tmp_path / 'x.md'
    doc.write_text('# Real-time set-up\n\n## Linux 6.12 and later: the fair server\n\n'
                   '```\n# not a heading\n```\n')
    assert _anchors(doc) == {'real-time-set-up', 'linux-612-and-later-the-fair-server'}
