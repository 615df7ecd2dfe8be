"""
``delaystab reproduce --quick``: every figure regenerated, and the numbers it reports hold.

One quick run (graph step h = 10 ms, coarse grids) into a temporary folder;
the tests check the numbers in report.json, not just that files exist.
"""
import json
import os
import re

from delaystab_ros import reproduce as rp
import numpy as np
import pytest

pytestmark = pytest.mark.graph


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
    assert len(files) == 14 and rep['figure_files'] == list(rp.FIGURE_FILES.values())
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


# ---------------------------------------------------------------------------
# compare_reports: the acceptance check between two report.json files
# (no reproduce run: small reports shaped like report.json)
# ---------------------------------------------------------------------------

def _report():
    return {
        'mode': 'quick', 'h_graph': 0.01, 'jobs': 2,
        'engine_boundary': {'0.05': 0.5585681025912228, '0.1': 0.639609902502819},
        'graph_bracket': {'0.05': [0.559, 0.5594], '0.1': [0.6404, 0.6406]},
        'basin_contains_undelayed': {'0.05': {'graph': True, 'engine': True}},
        'rate_alpha05_tau01': {'engine': 1.0954705899670472, 'graph_final_minus_twin': 0.0},
        'wall_time_s': 26.8,
        'task_times_s': {'graph_f35': 1.6, 'ref_e1': 1.2},
        'figures': {
            '4': {'png': 'fig04_hybrid_schematic.png', 'holds': True,
                  'switching_time': 0.20259777753012506},
            '9': {'graph_vs_reference': [
                {'delay': 0.1, 'max_abs_diff': 0.0015, 'agree_converged': 1.0},
                {'delay': 0.2, 'max_abs_diff': 0.002, 'agree_converged': 1.0}]},
            'switching_interval': {'taus': [0.05, 0.1, 0.2], 'graph': {'0.1': 0.2415}},
        },
    }


# numbers in _report() outside the excluded keys (jobs, wall_time_s, task_times_s)
N_NUMBERS = 1 + 2 + 4 + 2 + 1 + 6 + 3 + 1


def test_compare_identical_reports_reports_no_change():
    import copy
    r = rp.compare_reports(_report(), copy.deepcopy(_report()))
    assert r['identical'] and r['changes'] == [] and r['numbers_compared'] == N_NUMBERS
    assert r['max_abs_change'] == {'path': None, 'old': None, 'new': None, 'value': 0.0}
    assert r['max_rel_change']['value'] == 0.0


def test_compare_finds_a_changed_nested_number_with_its_path_and_size():
    old, new = _report(), _report()
    new['figures']['9']['graph_vs_reference'][1]['max_abs_diff'] = 0.0025     # +0.0005, +25%
    new['rate_alpha05_tau01']['graph_final_minus_twin'] = 1e-12              # from 0: rel inf
    new['graph_bracket']['0.1'][0] = 0.64041                                # tiny change in a list
    r = rp.compare_reports(old, new)
    assert not r['identical'] and r['numbers_compared'] == N_NUMBERS
    by_path = {c['path']: c for c in r['changes']}
    assert set(by_path) == {'figures/9/graph_vs_reference/1/max_abs_diff',
                            'rate_alpha05_tau01/graph_final_minus_twin', 'graph_bracket/0.1/0'}
    big = by_path['figures/9/graph_vs_reference/1/max_abs_diff']
    assert big['old'] == 0.002 and big['new'] == 0.0025
    assert big['abs_change'] == pytest.approx(5e-4, rel=1e-9)
    assert big['rel_change'] == pytest.approx(0.25, rel=1e-9)
    assert by_path['graph_bracket/0.1/0']['abs_change'] == pytest.approx(1e-5, rel=1e-6)
    assert r['max_abs_change']['path'] == 'figures/9/graph_vs_reference/1/max_abs_diff'
    assert r['max_abs_change']['value'] == pytest.approx(5e-4, rel=1e-9)
    assert r['max_rel_change']['path'] == 'rate_alpha05_tau01/graph_final_minus_twin'
    assert r['max_rel_change']['value'] == float('inf')
    assert r['changes'][0]['path'] == r['max_abs_change']['path']     # largest first
    line = rp.compare.format_comparison(r, 'old.json')
    assert '3 changed' in line and 'figures/9/graph_vs_reference/1/max_abs_diff' in line
    assert 'DIFFERENT' in line


def test_compare_calls_a_report_the_same_only_within_1e_12_and_with_nothing_lost():
    old, new = _report(), _report()
    new['graph_bracket']['0.1'][0] = old['graph_bracket']['0.1'][0] * (1 + 1e-15)
    new['figures']['beyond'] = {'a': 1.0}                                   # an addition
    line = rp.compare.format_comparison(rp.compare_reports(old, new))
    assert 'SAME NUMBERS to 1e-12 (only additions)' in line
    new['graph_bracket']['0.1'][0] = old['graph_bracket']['0.1'][0] * (1 + 1e-11)
    assert 'DIFFERENT' in rp.compare.format_comparison(rp.compare_reports(old, new))
    del new['figures']['9']
    new['graph_bracket']['0.1'][0] = old['graph_bracket']['0.1'][0]
    assert 'DIFFERENT' in rp.compare.format_comparison(rp.compare_reports(old, new))


def test_compare_ignores_timing_keys_and_says_which():
    old, new = _report(), _report()
    new['wall_time_s'] = 400.0
    new['task_times_s'] = {'graph_f35': 9.0, 'ref_e1': 0.1, 'ref_f7': 3.0}
    new['jobs'] = 1
    new['cached_compute_wall_time_s'] = 12.0
    r = rp.compare_reports(old, new)
    assert r['identical'] and r['changes'] == [] and r['only_in_new'] == []
    assert r['numbers_compared'] == N_NUMBERS
    assert r['excluded'] == ['cached_compute_wall_time_s', 'jobs', 'task_times_s', 'wall_time_s']
    assert 'excluded (timings, run facts): cached_compute_wall_time_s, jobs, task_times_s, ' \
           'wall_time_s' in rp.compare.format_comparison(r)
    # a result with "time" in its name is not a timing: it is compared
    new['figures']['4']['switching_time'] = 0.2
    r = rp.compare_reports(old, new)
    assert [c['path'] for c in r['changes']] == ['figures/4/switching_time']


def test_compare_reports_keys_and_items_present_in_one_report_only():
    old, new = _report(), _report()
    del new['figures']['9']['graph_vs_reference'][1]['agree_converged']
    new['figures']['switching_interval']['graph']['0.05'] = 0.109
    new['figures']['switching_interval']['taus'] = [0.05, 0.1]              # one item fewer
    new['basin_contains_undelayed']['0.05']['graph'] = False                # a yes/no flip
    new['mode'] = 'full'
    r = rp.compare_reports(old, new)
    assert not r['identical'] and r['changes'] == []
    assert r['only_in_old'] == ['figures/9/graph_vs_reference/1/agree_converged',
                                'figures/switching_interval/taus/2']
    assert r['only_in_new'] == ['figures/switching_interval/graph/0.05']
    assert {(o['path'], o['old'], o['new']) for o in r['other_changes']} == {
        ('mode', 'quick', 'full'), ('basin_contains_undelayed/0.05/graph', True, False)}
    text = rp.compare.format_comparison(r)
    assert 'only in the old report: figures/9/graph_vs_reference/1/agree_converged' in text
    assert 'only in the new report: figures/switching_interval/graph/0.05' in text
    # the other way round the roles swap
    back = rp.compare_reports(new, old)
    assert back['only_in_new'] == r['only_in_old'] and back['only_in_old'] == r['only_in_new']


def test_reproduce_compares_with_the_report_already_in_out(tmp_path, monkeypatch, capsys):
    """Without --compare-with, the report.json in --out is read before it is overwritten."""
    import types
    from delaystab_ros.reproduce import common, driver

    def make(R, cfg, out):
        value = R['t1']
        return common.section(1, 'fake.png', 'computed', 'numbers', '**Holds.**', True,
                              {'value': value}, summary={'fake_top': value})
    fig = types.SimpleNamespace(KEY=1, PNG='fake.png', TITLE='fake', CAPTION='caption',
                                tasks=lambda cfg: [common.Task('t1', float, ('2.5',), 1.0)],
                                make=make)
    monkeypatch.setattr(driver, 'FIGURES', [fig])
    (tmp_path / 'report.json').write_text(json.dumps(
        {'mode': 'quick', 'h_graph': 0.01, 'jobs': 7, 'fake_top': 2.0, 'wall_time_s': 1.0,
         'figures': {'1': {'png': 'fake.png', 'holds': True, 'value': 2.0}}}))
    rep = rp.reproduce(str(tmp_path), quick=True, jobs=1, progress=False)
    assert rep['fake_top'] == 2.5 and rep['figures']['1']['value'] == 2.5
    out = capsys.readouterr().out
    assert f'compared with {tmp_path / "report.json"}:' in out
    assert '2 changed; largest absolute change 0.5 at ' in out
    assert 'largest relative change 0.25 at ' in out
    assert 'only in the new' in out and 'excluded (timings, run facts): jobs' in out
    with open(tmp_path / 'report.json') as f:
        assert json.load(f) == rep
    # --compare-with names the report instead; it must be readable
    with pytest.raises(ValueError, match='cannot read a report'):
        rp.reproduce(str(tmp_path), quick=True, jobs=1, progress=False,
                     compare_with=str(tmp_path / 'missing.json'))


def test_compare_with_flag_must_name_a_readable_report(tmp_path, capsys):
    from delaystab_ros import cli
    parser = cli.build_parser()
    good = tmp_path / 'old.json'
    good.write_text('{"mode": "quick"}')
    args = parser.parse_args(['reproduce', '--out', str(tmp_path), '--compare-with', str(good)])
    assert args.compare_with == str(good) and args.func is cli.cmd_reproduce
    (tmp_path / 'bad.json').write_text('not json')
    for bad in ('missing.json', 'bad.json'):
        with pytest.raises(SystemExit):
            parser.parse_args(['reproduce', '--out', str(tmp_path),
                               '--compare-with', str(tmp_path / bad)])
        assert 'cannot read a report' in capsys.readouterr().err
