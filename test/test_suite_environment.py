"""The whole suite's own environment: the test command (``make test``, which CI runs) sets
HANDTRACK_FULL_SUITE=1, and then every optional piece that some test files skip without
(``pytest.importorskip``) must be there, so that a broken install fails the run instead of
passing it with those files skipped."""
import importlib
import os

import pytest

# the modules test files skip without, and which of them needs each
NEEDED = {
    'rclpy': 'the node tests (test_driver_node, test_faults_clock, test_viewer_*)',
    'playwright.sync_api': 'the browser tests (test_viewer_browser, test_viewer_render)',
    'viser': 'the viewer tests (test_viewer_render)',
    'matplotlib': 'the evaluation plots (test_eval_cli)',
}


@pytest.mark.skipif(os.environ.get('HANDTRACK_FULL_SUITE') != '1',
                    reason='only under the full test command (HANDTRACK_FULL_SUITE=1)')
@pytest.mark.parametrize('module', sorted(NEEDED))
def test_module_the_suite_would_otherwise_skip_is_importable(module):
    try:
        importlib.import_module(module)
    except ImportError as exc:      # pragma: no cover - the failure this test is for
        pytest.fail(f'{module} does not import ({exc}): {NEEDED[module]} would be skipped')
