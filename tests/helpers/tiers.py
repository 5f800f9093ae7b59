"""Which tests `make check`, the fast tier, leaves out, by name (tests/conftest.py marks them)."""

# The tests whose runs are paced by the wall clock (real-time launches, the bench's real-time
# rows, pages in a browser) and the long ones (compiling the kernels, the docs harnesses): what
# `make check`, the fast tier, leaves out (`-m "not e2e and not realtime and not slow"`). A path
# names a whole file, path::name a test (and its parameter sets).
REALTIME = (
    "tests/teleop/apps/test_bench.py",
    "tests/teleop/apps/test_launch_signals.py",
    "tests/teleop/apps/test_secure_default.py::test_a_default_launch_admits_only_its_own_certificates",
    "tests/teleop/apps/test_secure_default.py::test_insecure_is_explicit_and_warned",
    "tests/teleop/apps/test_trial_page.py",
    "tests/teleop/net/test_security.py::test_only_the_operator_changes_the_profile_and_the_proxy_logs_denials",
    "tests/teleop/operator/test_console.py",
    "tests/teleop/operator/test_console_run.py",
    "tests/teleop/operator/test_device_run.py",
    "tests/teleop/recording/test_rerun.py::test_the_proxy_records_the_achieved_delay_of_what_it_forwarded_in_real_time",
    "tests/teleop/recording/test_rerun.py::test_sigterm_leaves_complete_recordings_and_sigkill_readable_ones",
    "tests/teleop/recording/test_viewer.py",
    "tests/teleop/site/test_freeze.py",
    "tests/teleop/site/test_link_failures.py",
    "tests/teleop/site/test_link_emulation.py::test_realtime_run_with_impairments_reports_and_takes_netem_set_run",
    "tests/teleop/site/test_link_epochs.py::test_realtime_a_raise_above_the_bound_carries_on_is_reported_and_release_stays_fifo",
    "tests/teleop/site/test_networked.py::test_realtime_run_meets_loose_timing_and_agrees_with_in_process",
    "tests/teleop/site/test_networked.py::test_launcher_stops_everything_when_a_child_dies",
    "tests/test_docs_commands.py",
)
SLOW = (
    "tests/teleop/apps/test_precompile.py",
    "tests/teleop/apps/test_trial.py::test_a_stopped_trial_resumes_without_a_duplicate_row_and_a_failed_run_is_a_row",
    "tests/teleop/apps/test_trial.py::test_a_course_condition_runs_with_the_course_source_and_its_row_holds_the_task",
    "tests/teleop/kernels/test_aot.py",
    "tests/teleop/schemes/test_docs.py",
    "tests/teleop/studies/test_docs_studies.py",
    "tests/teleop/trials/test_docs_trials.py",
)


def named(nodeid: str, names: tuple[str, ...]) -> bool:
    path, _, rest = nodeid.partition("::")
    test = rest.split("[", 1)[0]
    return any(name == path or name == f"{path}::{test}" for name in names)
