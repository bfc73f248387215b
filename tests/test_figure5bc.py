"""Figure 5b-c (Section 7): the seed-split early indicators ATT_T and PERF_T and the factor R², on hand-made runs
whose outcome is set by their attention, a shuffled control, and a factor case computed by hand."""
import csv
import json
import os

import numpy as np
import pytest

import baselines as bl


def test_spearman_is_pearson_of_ranks_with_ties_sharing_their_mean_rank():
    assert bl._ranks(np.array([3.0, 1.0, 3.0, 2.0])).tolist() == [2.5, 0.0, 2.5, 1.0]
    # no ties: ρ = 1 - 6 Σd² / (n (n² - 1)) = 1 - 6 * 2 / 60
    assert bl.spearman([1, 2, 3, 4], [10, 30, 20, 40]) == pytest.approx(0.8)
    assert bl.spearman([1, 2, 3, 4], [1, 8, 27, 64]) == pytest.approx(1.0)  # only the order counts
    assert bl.spearman([1, 2, 3], [5, 5, 5]) != bl.spearman([1, 2, 3], [5, 5, 5])  # nan: constant
    assert bl.r_squared(np.array([1.0, 2, 3]), np.array([1.0, 2, 3])) == 1.0
    assert bl.r_squared(np.array([1.0, 2, 3]), np.full(3, 2.0)) == 0.0


def test_the_seed_split_never_scores_a_run_on_a_model_fitted_to_its_own_seed():
    rng = np.random.default_rng(0)
    X, y, seeds = rng.normal(size=(30, 3)), rng.normal(size=30), np.repeat([0, 1, 2], 10)
    pred = bl.seed_split_predict(X, y, seeds)
    w = np.linalg.lstsq(np.c_[np.ones(20), X[seeds != 2]], y[seeds != 2], rcond=None)[0]  # fit on seeds 0-1
    assert np.allclose(pred[seeds == 2], np.c_[np.ones(10), X[seeds == 2]] @ w)  # ... scores seed 2
    for s in (0, 1, 2):
        y2 = y.copy()
        y2[seeds == s] = rng.normal(size=10) * 100  # any targets for seed s
        pred2 = bl.seed_split_predict(X, y2, seeds)
        assert np.allclose(pred2[seeds == s], pred[seeds == s])  # seed s's scores never saw its targets
        assert not np.allclose(pred2[seeds != s], pred[seeds != s])  # the other seeds' models did
    rhos, r2 = bl.held_out_accuracy(X, y, seeds)
    assert len(rhos) == 3 and rhos[2] == pytest.approx(bl.spearman(pred[seeds == 2], y[seeds == 2]))
    assert r2 == pytest.approx(bl.r_squared(y, pred))


def hand_made_runs(shuffle=False, seeds=3, behaviours=10, steps=(100, 200, 300, 400, 500), seed=0):
    """Runs of 4 methods x `behaviours` behaviours x `seeds` seeds whose final loss is set by their attention:
    each run watches the animate quadrant (3) a share p ~ U(0, 1) of its steps (Random's seeds 0.2, 0.5, 0.8 in
    every behaviour) and ends at loss 0.5 exp(-2p), so log(Table 1 ratio) = 2p + one constant; its validation
    curve is noise. shuffle: the runs'
    attention logs are permuted among them (the outcome no longer follows from the attention)."""
    rng = np.random.default_rng(seed)
    runs = []
    for b in range(behaviours):
        for m in ("random", "gamma", "rnd", "delta"):
            for s in range(seeds):
                p = (0.2, 0.5, 0.8)[s] if m == "random" else rng.uniform()
                seen = np.where(rng.uniform(size=steps[-1]) < p, 3, rng.integers(-1, 3, steps[-1]))
                runs.append(dict(method=m, world="mixture", behavior=f"b{b}", seed=s, final_loss=0.5 * np.exp(-2 * p),
                                 curve=(list(steps), list(np.exp(rng.normal(size=len(steps))))), seen=seen))
    if shuffle:
        for r, seen in zip(runs, [runs[i]["seen"] for i in rng.permutation(len(runs))]):
            r["seen"] = seen
    return runs


def test_att_t_is_near_perfect_when_attention_sets_the_outcome_and_near_chance_when_shuffled():
    bc = bl.figure5bc(hand_made_runs())
    assert bc["n"] == 120 and bc["seeds"] == [0, 1, 2] and [row[0] for row in bc["b"]] == [100, 200, 300, 400, 500]
    for T, (att_rho, att_r2), (perf_rho, perf_r2) in bc["b"]:
        assert min(att_rho) > 0.9 and att_r2 > 0.8  # attention before T gives the outcome
        assert abs(np.mean(perf_rho)) < 0.3  # the noise curve does not
    shuffled = bl.figure5bc(hand_made_runs(shuffle=True))
    assert all(abs(np.mean(att_rho)) < 0.3 and att_r2 < 0.1 for _, (att_rho, att_r2), _ in shuffled["b"])
    assert shuffled["c"]["performance ~ attention"] < 0.05 < bc["c"]["performance ~ attention"] - 0.8
    md = bl.figure5bc_markdown(bc)
    assert "ATT_T has the higher ρ at 5 of 5 T: [100, 200, 300, 400, 500]" in md and "| 100 | 0.9" in md


def test_factor_r2_on_a_hand_made_case_equals_the_hand_computed_values():
    # 4 runs; attention (mean of each row) 0, 1, 2, 3; performance 0, 2, 1, 3; signals a, a, b, b
    data = dict(y=np.array([0.0, 2, 1, 3]), att=np.array([[0.0, 0], [0, 2], [1, 3], [3, 3]]),
                methods=np.array(["a", "a", "b", "b"]))
    c = bl.figure5c(data)
    # performance ~ attention: R² = cov² / (SS_att SS_perf) = 4² / (5 * 5)
    assert c["performance ~ attention"] == pytest.approx(0.64)
    # attention ~ signal: group means 0.5 and 2.5 leave 4 * 0.25 of SS 5
    assert c["attention ~ signal"] == pytest.approx(0.8)
    # performance ~ signal: group means 1 and 2 leave 4 * 1 of SS 5
    assert c["performance ~ signal"] == pytest.approx(0.2)
    # performance ~ attention + signal: slope 2 within each group fits every run
    assert c["performance ~ attention + signal"] == pytest.approx(1.0)


def test_figure5bc_needs_two_seeds_and_leaves_out_behaviours_without_random():
    assert bl.figure5bc(hand_made_runs(seeds=1)) is None
    runs = hand_made_runs()
    runs = [r for r in runs if not (r["behavior"] == "b0" and r["method"] == "random")]
    assert bl.figure5bc(runs)["n"] == 120 - 12  # b0 has no Random run: its 3 Random runs are gone, its 9 others go too


def write_fake_sweep(out, seeds, steps=300, every=100):
    """Finished run folders of random and gamma on mixture chasing (summary.json, metrics.csv, seen.npy), as
    compare --no-run reads them."""
    p = bl.compare_parser()
    argv = ["--methods", "random", "gamma", "--worlds", "mixture", "--animates", "chasing", "--seeds", str(seeds),
            "--steps", str(steps), "--eval-every", str(every), "--out", str(out)]
    configs = bl.sweep_configs(str(out), eval_every=every, **bl.sweep_spec(p, p.parse_args(argv)))
    rng = np.random.default_rng(0)
    for c in configs:
        d = bl.run_dir(c)
        os.makedirs(d)
        seen = rng.integers(-1, 4, steps)
        with open(os.path.join(d, "summary.json"), "w") as f:
            json.dump({"final_val_chasing": float(rng.uniform(0.1, 1)), "animate_noise_ratio": 1.0,
                       "share_q3_chasing": float(np.mean(seen == 3))}, f)
        with open(os.path.join(d, "metrics.csv"), "w", newline="") as f:
            w = csv.writer(f)
            w.writerows([["step", "val_chasing"]] + [[s, rng.uniform(0.1, 1)] for s in range(every, steps + 1, every)])
        np.save(os.path.join(d, "seen.npy"), seen)
    return argv


def test_compare_no_run_appends_figure5bc_to_tables_md_and_writes_its_png(tmp_path):
    bl.compare_main(write_fake_sweep(tmp_path / "two", seeds=2) + ["--no-run"])
    md = (tmp_path / "two" / "tables.md").read_text()
    assert "Figure 5b: early indicators" in md and "| performance ~ attention | " in md and "| 300 | " in md
    assert os.path.getsize(tmp_path / "two" / "figure5bc.png") > 0
    bl.compare_main(write_fake_sweep(tmp_path / "one", seeds=1) + ["--no-run"])  # one seed: nothing to hold out
    assert "Figure 5b" not in (tmp_path / "one" / "tables.md").read_text()
    assert not (tmp_path / "one" / "figure5bc.png").exists()


def test_randoms_extra_seeds_enter_its_baseline_but_not_the_seed_split():
    """With Random at more seeds than the other methods (the full preset: 10 against 3), a held-out seed that
    only Random ran would be a fold without the methods being compared: those runs are not rows, but their
    final losses are in every run's baseline, as in Table 1."""
    runs = hand_made_runs()
    extra = [dict(r, seed=r["seed"] + 3, final_loss=r["final_loss"] * 2) for r in runs if r["method"] == "random"]
    data = bl.indicator_data(runs + extra)
    assert sorted(set(data["seeds"].tolist())) == [0, 1, 2] and len(data["y"]) == 120
    first = runs[3]  # behaviour b0, gamma, seed 0
    base = [r["final_loss"] for r in runs + extra if r["method"] == "random" and r["behavior"] == "b0"]
    assert len(base) == 6 and data["y"][3] == pytest.approx(np.log(np.mean(base) / first["final_loss"]))
    assert bl.figure5bc(runs + extra)["seeds"] == [0, 1, 2]
