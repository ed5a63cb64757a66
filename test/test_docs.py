"""The documents (README.md, docs/*.md) against the files and the code.

* Every relative link resolves: the file (or folder) exists, and an anchor ``#x`` is a
  heading of the target by GitHub's slug rules (lower case; punctuation except ``-`` and
  ``_`` removed; spaces to ``-``; repeated headings get ``-1``, ``-2``, ...).
* Every ``--flag`` quoted after a tool in a command (``handtrack-demo --protocol``,
  ``python -m handtrack_ros.tools.bench_live --duration``, ``ros2 run handtrack_ros
  bag_play --rate``; console names are mapped to modules through setup.py's entry points)
  appears in that tool's ``--help`` output (``python -m <module> --help``, no ROS graph is
  started: only modules that build an argparse parser are asked). A flag quoted on its own
  (``--window``) must be an option of one of the tools, or of ros2/colcon.
* Every ROS parameter written as ``-p name:=value`` after a node (``--ros-args``) is
  declared by that node: the names are read from the node module's source (``declare(self,
  'name', ...)``, ``declare_parameter('name', ...)``, the driver's ``PARAMETERS`` table, and
  declaring helpers of other node modules it calls), without starting it. ``-p`` without a
  node, and ``ros2 param set ... NAME`` with an elided node, are checked against every
  node's parameters.

The checker itself is tested on small documents with one error each.
"""
from __future__ import annotations

import ast
from dataclasses import dataclass
import functools
import json
import os
from pathlib import Path
import re
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / 'README.md', *sorted((ROOT / 'docs').glob('*.md'))]
NODES_DIR = ROOT / 'handtrack_ros' / 'nodes'

# options of programs that are not this package's (quoted in the install instructions)
EXTERNAL_FLAGS = {'--ros-args', '--params-file', '--packages-select', '--help',
                  '--symlink-install', '--system-site-packages', '--from-paths',
                  '--ignore-src'}  # options of python -m venv, rosdep, colcon
BUILTIN_PARAMETERS = {'use_sim_time'}
SHELL = {'bash', 'sh', 'shell', 'console'}

FENCE = re.compile(r'^\s*(```|~~~)')
HEADING = re.compile(r'^(#{1,6})\s+(.*?)\s*#*\s*$')
INLINE_CODE = re.compile(r'(`+)(.+?)\1')
LINK = re.compile(r'!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+"[^"]*")?\s*\)')
REF_LINK = re.compile(r'^\s*\[[^\]]+\]:\s*(\S+)')
FLAG = re.compile(r'^\[?(--[A-Za-z][A-Za-z0-9-]*[A-Za-z0-9])(?:[=\]].*)?$')
INVOCATION = re.compile(r'(?:python3?\s+-m\s+(?P<mod>handtrack_ros(?:\.\w+)*)'
                        r'|ros2\s+run\s+handtrack_ros\s+(?P<run>[\w-]+)'
                        r'|(?<![\w./-])(?:\S*/)?(?P<cli>handtrack-[a-z0-9-]+))')
PARAM_SET = re.compile(r'ros2\s+param\s+set\s+(\S+)\s+([\w.]+)')
COMMAND_END = re.compile(r'\s(?:;|&&|\|\||\||&|#)(?:\s|$)|;')


@dataclass(frozen=True)
class Problem:
    doc: str
    line: int
    what: str

    def __str__(self) -> str:
        return f'{self.doc}:{self.line}: {self.what}'


# ---------------------------------------------------------------- markdown structure

def slug(text: str) -> str:
    """GitHub's anchor of a heading's text."""
    text = re.sub(r'!?\[([^\]]*)\]\([^)]*\)', r'\1', text)    # links: their text
    text = text.replace('`', '').replace('*', '')
    text = text.strip().lower()
    text = re.sub(r'[^\w\- ]', '', text)
    return text.replace(' ', '-')


def split_markdown(text: str) -> tuple[list[tuple[int, str]], list[tuple[int, str, str]]]:
    """(prose lines as (line number, text), code-block lines as (line number, text, the
    block's info string))."""
    prose, code = [], []
    info = None
    for n, line in enumerate(text.splitlines(), 1):
        m = FENCE.match(line)
        if m:
            info = line.strip()[3:].strip().lower() if info is None else None
            continue
        if info is None:
            prose.append((n, line))
        else:
            code.append((n, line, info))
    return prose, code


@functools.lru_cache(maxsize=None)
def anchors(path: Path) -> frozenset[str]:
    prose, _ = split_markdown(path.read_text(encoding='utf-8'))
    seen: dict[str, int] = {}
    out = set()
    for _, line in prose:
        m = HEADING.match(line)
        if not m:
            continue
        s = slug(m.group(2))
        k = seen.get(s, 0)
        seen[s] = k + 1
        out.add(s if k == 0 else f'{s}-{k}')
    return frozenset(out)


def link_problems(doc: Path) -> list[Problem]:
    prose, _ = split_markdown(doc.read_text(encoding='utf-8'))
    out = []
    for n, line in prose:
        bare = INLINE_CODE.sub('', line)
        targets = [m.group(1) for m in LINK.finditer(bare)]
        m = REF_LINK.match(bare)
        if m:
            targets.append(m.group(1))
        for t in targets:
            if re.match(r'^[a-z][a-z0-9+.-]*:', t):        # http:, https:, mailto:
                continue
            path, _, anchor = t.partition('#')
            target = (doc.parent / path).resolve() if path else doc
            if not target.exists():
                out.append(Problem(doc.name, n, f'link {t}: {path} does not exist'))
                continue
            if anchor:
                if target.suffix != '.md':
                    out.append(Problem(doc.name, n, f'link {t}: anchor into a non-markdown file'))
                elif anchor not in anchors(target):
                    out.append(Problem(doc.name, n, f'link {t}: no heading #{anchor} in '
                                                    f'{target.name}'))
    return out


# ---------------------------------------------------------------- commands in the documents

def commands(doc_text: str) -> list[tuple[int, str, bool]]:
    """(line, text, is_command): every logical line of a code block (with ``\\``
    continuations joined) and every inline code span of the prose. ``is_command`` is false
    for code blocks that are not shell (diagrams, program output, Python): there only
    invocations of the tools are looked for, not loose options."""
    prose, code = split_markdown(doc_text)
    out = []
    pending, start = '', 0
    for n, line, info in code:
        if not pending:
            start = n
        if line.rstrip().endswith('\\'):
            pending += line.rstrip()[:-1] + ' '
            continue
        out.append((start, pending + line, info in SHELL))
        pending = ''
    if pending:
        out.append((start, pending, True))
    for n, line in prose:
        for m in INLINE_CODE.finditer(line):
            out.append((n, m.group(2), True))
    return out


@dataclass
class Invocation:
    module: str          # handtrack_ros.x.y
    flags: list[str]     # --long options before --ros-args
    params: list[str]    # names of -p name:=value after --ros-args


def parse_invocations(text: str, console: dict[str, str]) -> tuple[list[Invocation],
                                                                   list[str], list[str]]:
    """Invocations of the package's tools in one command text, plus the flags and the
    ``-p`` parameters that belong to no invocation."""
    invs: list[Invocation] = []
    matches = list(INVOCATION.finditer(text))
    covered = []
    for i, m in enumerate(matches):
        end = matches[i + 1].start() if i + 1 < len(matches) else len(text)
        stop = COMMAND_END.search(text, m.end(), end)
        if stop:
            end = stop.start()
        if m.group('mod'):
            module = m.group('mod')
            if text.startswith('.<', m.end()):      # a template: handtrack_ros.nodes.<module>
                continue
        else:
            name = m.group('run') or m.group('cli')
            if name not in console:
                invs.append(Invocation(f'?{name}', [], []))
                covered.append((m.start(), end))
                continue
            module = console[name]
        args = text[m.end():end].split()
        flags, params = _split_args(args)
        invs.append(Invocation(module, flags, params))
        covered.append((m.start(), end))
    rest = ''.join(' ' if any(a <= k < b for a, b in covered) else c for k, c in enumerate(text))
    flags, params = _split_args(rest.split(), all_ros=False)
    return invs, flags, params


def _split_args(args: list[str], all_ros: bool = True) -> tuple[list[str], list[str]]:
    flags, params = [], []
    ros = False
    for k, a in enumerate(args):
        if a == '--ros-args':
            ros = True
            continue
        if a == '-p' and k + 1 < len(args) and ':=' in args[k + 1]:
            params.append(args[k + 1].split(':=')[0].lstrip('['))
            continue
        if ros and all_ros:
            continue
        m = FLAG.match(a.rstrip(',.;:)'))
        if m:
            flags.append(m.group(1))
    return flags, params


# ---------------------------------------------------------------- what the code offers

def console_scripts() -> dict[str, str]:
    text = (ROOT / 'setup.py').read_text(encoding='utf-8')
    return dict(re.findall(r"'([\w-]+)\s*=\s*([\w.]+):main'", text))


def module_file(module: str) -> Path | None:
    p = ROOT.joinpath(*module.split('.'))
    for f in (p.with_suffix('.py'), p / '__main__.py'):
        if f.is_file():
            return f
    return None


def _has_parser(module: str) -> bool:
    f = module_file(module)
    return f is not None and 'ArgumentParser' in f.read_text(encoding='utf-8')


# One interpreter prints the --help of every module asked (imports shared: fast).
_HELP_SCRIPT = r"""
import contextlib, io, json, runpy, sys
out = {}
for module in sys.argv[1:]:
    buf = io.StringIO()
    sys.argv = [module, '--help']
    code = 'returned without exiting'
    try:
        with contextlib.redirect_stdout(buf):
            runpy.run_module(module, run_name='__main__', alter_sys=True)
    except SystemExit as exc:
        code = exc.code or 0
    out[module] = [code, buf.getvalue()]
print(json.dumps(out))
"""


def _run_help(modules: list[str]) -> dict[str, frozenset[str]]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT)] + [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p]))
    res = subprocess.run([sys.executable, '-c', _HELP_SCRIPT, *modules], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, f'--help of {modules} failed: {res.stderr[-800:]}'
    out = {}
    for module, (code, text) in json.loads(res.stdout.splitlines()[-1]).items():
        assert code == 0, f'python -m {module} --help: exit {code}'
        out[module] = frozenset(re.findall(r'(?<![\w-])(--[A-Za-z][\w-]*)', text))
    return out


_HELP: dict[str, frozenset[str]] = {}


def help_flags(module: str) -> frozenset[str] | None:
    """Long options in ``python -m module --help``; None if the module has no argparse
    parser (a ROS node: asking it would start it). The first call asks every tool of
    setup.py at once."""
    if not _has_parser(module):
        return None
    if not _HELP:
        _HELP.update(_run_help(sorted({m for m in console_scripts().values() if _has_parser(m)}
                                      | {'handtrack_ros.io'})))
    if module not in _HELP:
        _HELP.update(_run_help([module]))
    return _HELP[module]


def _declared_in(tree: ast.AST) -> set[str]:
    names = set()
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        fn = node.func
        fname = fn.id if isinstance(fn, ast.Name) else fn.attr if isinstance(
            fn, ast.Attribute) else ''
        args = node.args
        if fname == 'declare' and len(args) >= 2:
            arg = args[1]
        elif fname == 'declare_parameter' and args:
            arg = args[0]
        else:
            continue
        if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
            names.add(arg.value)
    return names


@functools.lru_cache(maxsize=None)
def _node_sources() -> dict[str, ast.Module]:
    return {f.stem: ast.parse(f.read_text(encoding='utf-8')) for f in NODES_DIR.glob('*.py')}


@functools.lru_cache(maxsize=None)
def declared_parameters(module: str) -> frozenset[str] | None:
    """Parameters the node module declares (None: not a node module)."""
    if not module.startswith('handtrack_ros.nodes.'):
        return None
    trees = _node_sources()
    tree = trees.get(module.rsplit('.', 1)[1])
    if tree is None:
        return None
    helpers = {}                    # function name -> its declarations, in any node module
    for t in trees.values():
        for fn in ast.walk(t):
            if isinstance(fn, ast.FunctionDef):
                helpers.setdefault(fn.name, set()).update(_declared_in(fn))
    names = set(_declared_in(tree)) | BUILTIN_PARAMETERS
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            names |= helpers.get(node.func.id, set())
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Dict) and any(
                isinstance(t, ast.Name) and t.id == 'PARAMETERS' for t in node.targets):
            names |= {k.value for k in node.value.keys if isinstance(k, ast.Constant)}
    return frozenset(names)


@functools.lru_cache(maxsize=None)
def all_parameters() -> frozenset[str]:
    out = set()
    for stem in _node_sources():
        out |= declared_parameters(f'handtrack_ros.nodes.{stem}') or set()
    return frozenset(out)


@functools.lru_cache(maxsize=None)
def all_tool_flags() -> frozenset[str]:
    out = set(EXTERNAL_FLAGS)
    for module in sorted(set(console_scripts().values())) + ['handtrack_ros.io']:
        out |= help_flags(module) or set()
    return frozenset(out)


def _node_of(path: str, console: dict[str, str]) -> str | None:
    """``/hand/hand_solver`` -> the module of the node named hand_solver."""
    name = path.rstrip('/').rsplit('/', 1)[-1]
    module = console.get(name)
    return module if module and module.startswith('handtrack_ros.nodes.') else None


def command_problems(doc: Path) -> list[Problem]:
    console = console_scripts()
    out = []
    for n, text, is_command in commands(doc.read_text(encoding='utf-8')):
        invs, loose_flags, loose_params = parse_invocations(text, console)
        if not is_command:
            loose_flags, loose_params = [], []
        if re.search(r'ros2 run (?!handtrack_ros\b)[\w-]+ ', text):
            loose_params = []       # another package's node (robot_state_publisher, ...)
        for inv in invs:
            if inv.module.startswith('?'):
                out.append(Problem(doc.name, n, f'{inv.module[1:]}: not an executable of '
                                                f'setup.py'))
                continue
            if module_file(inv.module) is None:
                out.append(Problem(doc.name, n, f'python -m {inv.module}: no such module'))
                continue
            known = help_flags(inv.module)
            for f in inv.flags:
                if known is None:
                    out.append(Problem(doc.name, n, f'{inv.module} takes no option {f} '
                                                    f'(it has no command-line parser)'))
                elif f not in known:
                    out.append(Problem(doc.name, n, f'{inv.module}: {f} is not in its --help'))
            declared = declared_parameters(inv.module)
            for p in inv.params:
                if declared is None:
                    out.append(Problem(doc.name, n, f'{inv.module} is not a node: -p {p}'))
                elif p not in declared:
                    out.append(Problem(doc.name, n, f'{inv.module} declares no parameter {p}'))
        for f in loose_flags:
            if f not in all_tool_flags():
                out.append(Problem(doc.name, n, f'{f}: an option of none of the tools'))
        for p in loose_params:
            if p not in all_parameters():
                out.append(Problem(doc.name, n, f'-p {p}: a parameter of none of the nodes'))
        for m in PARAM_SET.finditer(text):
            module = _node_of(m.group(1), console)
            known_p = declared_parameters(module) if module else all_parameters()
            if m.group(2) not in known_p:
                out.append(Problem(doc.name, n, f'ros2 param set {m.group(1)} {m.group(2)}: '
                                                f'no such parameter'))
    return out


# ---------------------------------------------------------------- tests on the documents

@pytest.mark.parametrize('doc', DOCS, ids=lambda p: p.name)
def test_relative_links_resolve(doc):
    problems = link_problems(doc)
    assert not problems, '\n'.join(map(str, problems))


@pytest.mark.parametrize('doc', DOCS, ids=lambda p: p.name)
def test_quoted_options_and_parameters_exist(doc):
    problems = command_problems(doc)
    assert not problems, '\n'.join(map(str, problems))


def test_documents_are_found_and_quote_tools():
    assert (ROOT / 'README.md') in DOCS and len(DOCS) > 5
    n = 0
    for doc in DOCS:
        for _, text, _ in commands(doc.read_text(encoding='utf-8')):
            n += len(parse_invocations(text, console_scripts())[0])
    assert n > 20           # the checks above saw the commands


# ---------------------------------------------------------------- tests of the checker

def test_slugs_follow_github():
    assert slug('Frame format (version 1)') == 'frame-format-version-1'
    assert slug('imu_driver (`handtrack_ros/nodes/driver_node.py`)') == \
        'imu_driver-handtrack_rosnodesdriver_nodepy'
    assert slug('Fusion (Eqs. (17)–(18))') == 'fusion-eqs-1718'
    assert slug('M3: heading correction') == 'm3-heading-correction'


def test_checker_reports_each_error(tmp_path):
    (tmp_path / 'docs').mkdir()
    (tmp_path / 'docs' / 'b.md').write_text('# B page\n\n## Same\n\n## Same\n')
    doc = tmp_path / 'a.md'
    doc.write_text('\n'.join([
        '# A',
        '[ok](docs/b.md#b-page) [ok2](docs/b.md#same-1) [self](#a) [web](https://x.org/y)',
        '[missing](docs/c.md) [anchor](docs/b.md#nope) [self](#nope)',
        '```bash',
        '# [not a link](nowhere.md)',
        'python -m handtrack_ros.tools.demo --protocol P1 --protocl P2 \\',
        '    --seed 1',
        'handtrack-evaluate x --methods B --no-such-option',
        'python -m handtrack_ros.nodes.solver_node --ros-args -p method:=M3 -p marker_rat:=1',
        'ros2 run handtrack_ros imu_driver --ros-args -p port:=/dev/x -p use_sim_time:=true',
        'handtrack-nonexistent --x',
        '```',
        'Prose: `handtrack-demo --domain 3`, `--window`, `--windw`, `-p record_file:=a`, '
        '`-p recordfile:=a`, `ros2 param set /hand/hand_solver methd M3`.',
    ]) + '\n')
    links = [p.what for p in link_problems(doc)]
    assert len(links) == 3, links
    assert any('docs/c.md' in w for w in links)
    assert any('#nope' in w and 'b.md' in w for w in links)
    assert any('#nope' in w and 'a.md' in w for w in links)
    flags = [p.what for p in command_problems(doc)]
    expected = ['--protocl', '--no-such-option', 'marker_rat', 'handtrack-nonexistent',
                '--windw', 'recordfile', 'methd']
    for e in expected:
        assert sum(e in w for w in flags) == 1, (e, flags)
    assert len(flags) == len(expected), flags


def test_node_parameters_are_read_from_the_code():
    driver = declared_parameters('handtrack_ros.nodes.driver_node')
    composed = declared_parameters('handtrack_ros.nodes.composed')
    fusion = declared_parameters('handtrack_ros.nodes.fusion_node')
    assert {'port', 'record_file', 'qos_depth'} <= driver
    assert {'rate_from_stamps', 'initial_pose.duration', 'frame_timeout'} <= fusion
    # declared in fusion_node's helper that the composed node calls
    assert {'initial_pose.duration', 'realtime_priority', 'port'} <= composed
    assert 'frame_timeout' not in composed
    assert declared_parameters('handtrack_ros.tools.demo') is None
