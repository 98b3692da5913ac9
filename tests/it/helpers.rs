//! The test helpers' own promises (tests/it/common): what they report cannot be a pass where the thing checked is
//! missing.

use crate::common::*;

use std::time::Duration;

#[test]
#[should_panic(expected = "no line of /metrics starts with `pedcast_no_such_gauge`")]
fn a_metric_the_server_does_not_emit_fails_the_test_that_reads_it() {
    metric(shared(), "pedcast_no_such_gauge");
}

#[test]
#[should_panic(expected = "no line of /metrics starts with `pedcast_inferences_runing`")]
fn a_wait_for_a_misspelt_gauge_back_to_zero_fails_instead_of_passing_at_once() {
    wait_for("the misspelt gauge back to 0", Duration::from_secs(2), || metric(shared(), "pedcast_inferences_runing") == 0.0);
}

#[test]
fn a_metric_at_zero_is_zero_and_one_with_labels_is_summed() {
    let text = "# TYPE pedcast_x gauge\npedcast_x{model=\"a\"} 0\npedcast_x{model=\"b\"} 2.5\npedcast_y 0\n";
    assert_eq!(metric_in(text, "pedcast_x"), Some(2.5));
    assert_eq!(metric_in(text, "pedcast_y"), Some(0.0));
    assert_eq!(metric_in(text, "pedcast_z"), None);
    // once a scene has run, the shared server's running gauge is there (back at 0 unless another test runs one)
    let (status, body) = post_json(&shared().url("/v1/predict"), &synth(3, 1, 1, 2.5));
    assert_eq!(status, 200, "{body}");
    assert!(metric(shared(), "pedcast_inferences_running") >= 0.0);
}

#[test]
fn a_skip_says_why_on_stderr_and_is_counted_in_the_file_make_test_prints() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("skipped.txt");
    skip_into(&file, "helpers::one", "no table for this CPU");
    skip_into(&file, "helpers::two", "no browser");
    let text = std::fs::read_to_string(&file).expect("the skip file");
    assert_eq!(text, "SKIPPED helpers::one: no table for this CPU\nSKIPPED helpers::two: no browser\n");
}
