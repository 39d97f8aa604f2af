"""The runnable examples in the docstrings hold."""

import doctest

import pytest

from circlecal import api, camera, conics, datasets, demo, exports, io, linalg, segments
from circlecal.calibration import board, crossval, diagnostics, selection
from circlecal.detection import batch, edges, ellipses, grid
from circlecal.simulate import studies, surroundings


@pytest.mark.parametrize("module", [api, camera, conics, datasets, demo, exports, io, linalg,
                                    segments, batch, edges, ellipses, grid, board, selection,
                                    crossval, diagnostics, studies, surroundings])
def test_docstring_examples(module):
    result = doctest.testmod(module)
    assert result.attempted > 0 and result.failed == 0
