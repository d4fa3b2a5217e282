"""README and docs/: every relative link resolves inside the repository."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / 'README.md', *sorted((ROOT / 'docs').glob('*.md'))]
LINK = re.compile(r'\]\(([^)\s]+)\)')


def _links(path: Path) -> list[str]:
    text = re.sub(r'```.*?```', '', path.read_text(), flags=re.S)  # not inside code blocks
    return [m.group(1) for m in LINK.finditer(text)]


@pytest.mark.parametrize('doc', DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves_inside_the_repository(doc):
    for link in _links(doc):
        if re.match(r'[a-z]+:', link):  # http:, https:, mailto:
            continue
        target = (doc.parent / link.split('#')[0]).resolve()
        assert target.is_relative_to(ROOT), f'{doc.name}: {link} leaves the repository'
        assert target.exists(), f'{doc.name}: {link} does not exist'


def test_the_readme_maps_every_doc():
    readme = (ROOT / 'README.md').read_text()
    missing = [p.name for p in DOCS[1:] if f'(docs/{p.name})' not in readme]
    assert not missing, f'README.md does not link {missing}'


def test_the_parameter_doc_is_the_parameter_table():
    from uaman_config.params import PARAMETERS_DOC_HEAD, markdown_table
    doc = (ROOT / 'docs' / 'parameters.md').read_text()
    assert doc == PARAMETERS_DOC_HEAD + markdown_table(), \
        'docs/parameters.md is stale: python -m uaman_config.params > docs/parameters.md'
