"""The runnable examples in the docstrings hold."""

import doctest

import pytest

from circlecal import conics, linalg, segments
from circlecal.detect import edges
from circlecal.simulate import surroundings


@pytest.mark.parametrize("module", [conics, linalg, segments, edges, surroundings])
def test_docstring_examples(module):
    result = doctest.testmod(module)
    assert result.attempted > 0 and result.failed == 0
