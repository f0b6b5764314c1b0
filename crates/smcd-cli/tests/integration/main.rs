//! The integration tests of `smcd-cli`, one binary: each module was a test target of
//! its own, and linking ~30 binaries that each carry the dependencies cost minutes and
//! gigabytes on a clean build. Tests that install a global allocator (or need a feature)
//! stay separate targets beside this directory.

#[path = "../common/mod.rs"]
mod common;

mod ant_end_to_end;
mod ant_eval_log_reads_back;
mod ant_run_tiny_end_to_end;
mod bad_input_is_one_line_error;
mod bench_workload_errors;
mod control_log_reads_back;
mod drone_and_interpret_tiny_end_to_end;
mod drone_log_reads_back;
mod predict_runs_lv_from_train;
mod run_tiny_end_to_end;
mod sweep_writes_rows_and_resumes;
