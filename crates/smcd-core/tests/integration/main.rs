//! The integration tests of `smcd-core`, one binary: each module was a test target of
//! its own, and linking ~30 binaries that each carry the dependencies cost minutes and
//! gigabytes on a clean build. Tests that install a global allocator (or need a feature)
//! stay separate targets beside this directory.

#[path = "../common/mod.rs"]
mod common;
#[path = "../plan_common/mod.rs"]
mod plan_common;

mod bad_input_keeps_state;
mod batched_rollout_matches_naive;
mod bf16_filter_matches_naive;
mod bf16_rollout_matches_emulation;
mod config_names_round_trip;
mod exact_bayes_update;
mod filter_adapts_to_hidden_mask;
mod filter_jacobian_matches_model;
mod flip_frequency_matches_q;
mod gd_adapter_lowers_error;
mod jacobian_and_gradients_match_finite_differences;
mod particle_forward_matches_naive;
mod planner_bad_configs_are_errors;
mod planner_thread_count_determinism;
mod planner_updates_follow_their_rules;
mod planner_warm_start_shifts;
mod planners_find_analytic_optimum;
mod resampling_is_unbiased;
mod run_equals_steps;
mod standardization;
mod step_phases;
mod step_predictions_match_naive;
mod thread_count_determinism;
mod training_reduces_loss;
mod vrnn_training_is_deterministic;
mod vrnn_weights_file_errors;
mod weights_file_errors;
