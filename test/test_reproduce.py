"""``delaystab reproduce --quick``: every figure regenerated, and the numbers it reports hold.

One quick run (graph step h = 10 ms, coarse grids) into a temporary folder;
the tests check the numbers in report.json, not just that files exist.
"""
import json
import os
import re

import numpy as np
import pytest

from delaystab_ros import reproduce as rp


@pytest.fixture(scope='module')
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp('reproduce_quick')
    report = rp.reproduce(str(out), quick=True, progress=False)
    return str(out), report


def test_graph_and_engine_boundaries_agree_within_the_stated_sampled_data_error(quick):
    _, rep = quick
    assert rep['h_graph'] == 0.01
    for tau in ('0.05', '0.1'):
        g, e = rep['graph_boundary'][tau], rep['engine_boundary'][tau]
        bound = rep['sampled_data_error_bound'][tau]
        half = rep['graph_bracket_halfwidth'][tau]
        assert 0 < bound < 0.05 and 0 < half < bound
        assert abs(g - e) <= bound + half
        # the direct estimate z0 - z(T) of the graph is within the bound too, and its
        # offset from the engine is the predicted zero-order-hold offset (h/2) dC/dtau
        direct = rep['graph_boundary_direct'][tau]
        assert abs(direct - e) <= bound
        assert abs((direct - e) - rep['predicted_sampled_offset'][tau]) <= 0.1 * bound
        lo, hi = rep['graph_bracket'][tau]
        assert lo <= direct <= hi
        assert rep['graph_monotone'][tau]
    assert rep['boundaries_agree_within_bound'] is True


def test_delayed_basin_strictly_contains_the_undelayed_one(quick):
    _, rep = quick
    for tau in ('0.05', '0.1'):
        assert rep['engine_boundary'][tau] > 0.5          # c > alpha/2, alpha = 1
        assert rep['graph_bracket'][tau][0] > 0.5         # even the bracket's lower end
        assert rep['basin_contains_undelayed'][tau] == {'graph': True, 'engine': True}
    assert rep['engine_boundary']['0.1'] > rep['engine_boundary']['0.05']


def test_fitted_rate_at_alpha_half_tau_0_1_exceeds_rho_0(quick):
    _, rep = quick
    r = rep['rate_alpha05_tau01']
    assert rep['rho_0'] == 1.0
    assert r['engine'] > 1.0 and r['graph'] > 1.0
    assert abs(r['graph'] - r['twin']) < 1e-9             # the graph is the sampled twin
    assert r['graph_final_minus_twin'] < 1e-12
    assert r['rho_delay'] == pytest.approx(1.0767044, abs=1e-6)


def _png_size(path):
    with open(path, 'rb') as f:
        head = f.read(24)
    assert head[:8] == b'\x89PNG\r\n\x1a\n', f'{path} is not a PNG'
    return int.from_bytes(head[16:20], 'big'), int.from_bytes(head[20:24], 'big')


def test_every_figure_is_a_non_trivial_png(quick):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    out, rep = quick
    files = list(rp.FIGURE_FILES.values()) + list(rp.EXTRA_FILES.values())
    assert len(files) == 12 and rep['figure_files'] == list(rp.FIGURE_FILES.values())
    for name in files:
        path = os.path.join(out, name)
        assert os.path.getsize(path) > 20000, name
        w, h = _png_size(path)
        assert w >= 600 and h >= 400, (name, w, h)
        img = plt.imread(path)[..., :3]
        # a real plot: many distinct colours and a good share of non-white pixels
        assert img.std() > 0.05, name
        assert np.mean(img.min(axis=-1) < 0.9) > 0.03, name


def test_report_has_a_section_per_figure_with_caption_numbers_and_verdict(quick):
    out, rep = quick
    text = open(os.path.join(out, 'REPORT.md')).read()
    assert re.search(r'in \*\*[0-9.]+ s\*\* wall time', text.split('\n## ')[0])
    sections = re.split(r'\n## ', text)
    for k in range(1, 11):
        sec = [s for s in sections if s.startswith(f'Figure {k}:')]
        assert len(sec) == 1, k
        body = sec[0]
        assert f'({rp.FIGURE_FILES[k]})' in body
        assert "**Paper's caption.**" in body and '**Numbers.**' in body
        assert '**Verdict.**' in body and '|' in body
    for name in rp.EXTRA_FILES.values():
        assert f'({name})' in text
    # where a claim holds only once corrected, the ERRATA item is named
    fig1 = [s for s in sections if s.startswith('Figure 1:')][0]
    assert 'ERRATA 1' in fig1.split('**Verdict.**')[1]
    fig10 = [s for s in sections if s.startswith('Figure 10:')][0]
    assert 'ERRATA 7' in fig10.split('**Verdict.**')[1]
    assert 'ERRATA 6' in text and 'ERRATA 8' in text and 'ERRATA 3' in text


def test_report_json_holds_the_figure_verdicts_as_strict_json(quick):
    out, rep = quick
    with open(os.path.join(out, 'report.json')) as f:
        disk = json.load(f)
    assert disk == rep
    assert set(rep['figures']) == {str(k) for k in range(1, 11)} | set(rp.EXTRA_FILES)
    f = rep['figures']
    assert f['1']['agreement_corrected'] >= 0.98 and f['1']['agreement_printed'] <= 0.02
    assert f['2']['z_star_outside'] == pytest.approx(0.3)
    assert abs(f['5']['median_ratio_reference'] - 1.0) < 0.2
    assert f['5']['sign_agreement_reference'] == 1.0
    assert f['7']['nested'] and f['7']['large_tau_fails']
    assert f['10']['printed_fails']
    si = f['switching_interval']
    i = si['taus'].index(0.1)
    assert si['theory'][i] == pytest.approx(0.20260, abs=1e-5) and si['printed'][i] < 0
    assert rep['mode'] == 'quick' and rep['wall_time_s'] > 0
