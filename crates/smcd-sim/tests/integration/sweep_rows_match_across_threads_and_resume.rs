//! A small sweep gives the same rows (less wall time) on rayon pools of 1, 2 and 8
//! threads, and when it is stopped mid-way (part of the rows written, the last line cut
//! in half) and resumed: the same rows, each cell once, the finished cells not run again.

use std::path::Path;

use smcd_sim::sweep::{
    CellResult, NoSweepProgress, Protocol, Sampling, SweepDir, SweepSpec, read_rows, run_sweep,
};

/// A filter sweep over 8 cells with two training dropout rates (two models), and a
/// control sweep over 4 cells (two models shared by every cell). Tiny models and tasks.
fn specs() -> Vec<SweepSpec> {
    let axes = |list: &[(&str, &str)]| {
        list.iter()
            .map(|(n, v)| (n.to_string(), v.split(',').map(str::to_string).collect()))
            .collect()
    };
    let filter = SweepSpec::from_strings(
        Protocol::Filter,
        axes(&[
            // 300 particles: more than a filter chunk, so each filter step splits too.
            ("particles", "10,300"),
            ("sigma_obs", "0.05,0.1"),
            ("dropout", "0.3,0.5"),
            ("latent", "16"),
            ("tasks", "4"),
            ("episodes", "4"),
            ("epochs", "1"),
            ("heldout_tasks", "3"),
            ("burn_in", "5"),
            ("lookahead", "3"),
        ]),
        Sampling::Grid,
        5,
    )
    .unwrap();
    let control = SweepSpec::from_strings(
        Protocol::Control,
        axes(&[
            ("dt_s", "0.05,0.1"),
            ("feedback", "measured,predicted"),
            ("latent", "8"),
            ("tasks", "2"),
            ("episodes", "2"),
            ("epochs", "1"),
            ("repetitions", "2"),
            ("steps", "12"),
            ("particles", "20"),
            ("pf_particles", "20"),
        ]),
        Sampling::Grid,
        6,
    )
    .unwrap();
    vec![filter, control]
}

fn results(spec: &SweepSpec, threads: usize, dir: Option<&Path>) -> (Vec<CellResult>, usize) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let dir = dir.map(SweepDir::new);
    let out = pool
        .install(|| run_sweep(spec, dir.as_ref(), &NoSweepProgress))
        .unwrap();
    (out.rows.into_iter().map(|r| r.result).collect(), out.ran)
}

#[test]
fn rows_do_not_depend_on_the_thread_count() {
    for spec in specs() {
        let (one, ran) = results(&spec, 1, None);
        assert_eq!(ran, spec.cells().len());
        assert!(
            one.iter()
                .all(|r| r.error.is_none() && !r.metrics.is_empty()),
            "{one:?}"
        );
        for threads in [2, 8] {
            assert_eq!(results(&spec, threads, None).0, one, "{threads} threads");
        }
        // Different cells give different numbers: the rows are not all one cell's.
        let primary = spec.protocol().metrics()[0].name.clone();
        let first = one[0].metrics.get(&primary).copied();
        assert!(
            one.iter()
                .any(|r| r.metrics.get(&primary).copied() != first)
        );
    }
}

#[test]
fn a_stopped_sweep_resumes_to_the_same_rows() {
    for spec in specs() {
        let n = spec.cells().len();
        let full = tempfile::tempdir().unwrap();
        let (reference, _) = results(&spec, 2, Some(full.path()));
        let text = std::fs::read_to_string(full.path().join("sweep.jsonl")).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), n);

        // Stopped after 3 rows, in the middle of writing the 4th.
        let stopped = tempfile::tempdir().unwrap();
        let mut partial: String = lines[..3].iter().map(|l| format!("{l}\n")).collect();
        partial.push_str(&lines[3][..lines[3].len() / 2]);
        std::fs::write(stopped.path().join("sweep.jsonl"), partial).unwrap();
        let dir = SweepDir::new(stopped.path());
        let out = run_sweep(&spec, Some(&dir), &NoSweepProgress).unwrap();
        assert!(out.partial_line);
        assert_eq!((out.reused, out.ran), (3, n - 3));
        let resumed: Vec<CellResult> = out.rows.into_iter().map(|r| r.result).collect();
        assert_eq!(resumed, reference);

        // The file now holds each cell exactly once, and a third run has nothing to do.
        let file = read_rows(&dir.rows_path()).unwrap();
        assert!(!file.partial_line);
        let mut keys: Vec<String> = file.rows.iter().map(|r| r.result.key()).collect();
        keys.sort();
        keys.dedup();
        assert_eq!((file.rows.len(), keys.len()), (n, n));
        let again = run_sweep(&spec, Some(&dir), &NoSweepProgress).unwrap();
        assert_eq!((again.reused, again.ran, again.trained), (n, 0, 0));
        let again: Vec<CellResult> = again.rows.into_iter().map(|r| r.result).collect();
        assert_eq!(again, reference);
    }
}

/// Models come from the folder's cache on a resume: trained once per distinct training
/// configuration, and a cell run from a cached model gives the row of a fresh one.
#[test]
fn models_are_trained_once_per_training_configuration() {
    let spec = &specs()[0];
    let dir = tempfile::tempdir().unwrap();
    let sweep = SweepDir::new(dir.path());
    let out = run_sweep(spec, Some(&sweep), &NoSweepProgress).unwrap();
    assert_eq!(out.trained, 2, "two dropout rates, two models");
    let models = std::fs::read_dir(dir.path().join("models"))
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "safetensors")
        })
        .count();
    assert_eq!(models, 2);
    // Forget the rows, keep the models: every cell runs again, no model is trained.
    std::fs::remove_file(sweep.rows_path()).unwrap();
    let again = run_sweep(spec, Some(&sweep), &NoSweepProgress).unwrap();
    assert_eq!((again.trained, again.ran), (0, spec.cells().len()));
    let a: Vec<CellResult> = out.rows.into_iter().map(|r| r.result).collect();
    let b: Vec<CellResult> = again.rows.into_iter().map(|r| r.result).collect();
    assert_eq!(a, b);
}
