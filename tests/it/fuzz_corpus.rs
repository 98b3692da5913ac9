//! The fuzz targets' committed seed corpus (fuzz/corpus; docs/development.md, "Fuzzing and conformance"), replayed by plain
//! `cargo test` with the targets' own checks (fuzz/src/lib.rs), so that every input a fuzz run once failed on,
//! kept there, stays fixed without cargo fuzz. The gRPC seeds are the REST seeds that parse, as the messages
//! `grpc::from_core` makes of them, so that both targets start from the same scenes;
//! `PEDCAST_WRITE_FUZZ_CORPUS=1 cargo test --test it fuzz_corpus` rewrites them after the REST seeds change (and
//! fails: a run that writes checks nothing; the next run checks).

use crate::common;

use crate::fuzz_checks;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use pedcast::grpc::{self, pb};
use pedcast::scene::PredictRequest;
use pedcast::wire::BatchRequest;
use prost::Message;

fn corpus(target: &str) -> PathBuf {
    common::root().join("fuzz/corpus").join(target)
}

fn files(target: &str) -> BTreeMap<String, Vec<u8>> {
    let files = files_in(&corpus(target));
    assert!(files.len() >= 5, "fuzz/corpus/{target} has {} files", files.len());
    files
}

fn files_in(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("entry").path())
        .filter(|p| p.is_file())
        .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).expect("read")))
        .collect()
}

/// What the rest_json target does with one input, without libFuzzer.
fn rest_json(data: &[u8]) {
    match pedcast::wire::json::parse::<PredictRequest>(data) {
        Ok(req) => fuzz_checks::check_request(&req),
        Err(e) => fuzz_checks::check_error(&e),
    }
    if let Ok(batch) = pedcast::wire::json::parse::<BatchRequest>(data) {
        for raw in &batch.scenes {
            match pedcast::wire::json::parse::<PredictRequest>(raw.get().as_bytes()) {
                Ok(req) => fuzz_checks::check_request(&req),
                Err(e) => fuzz_checks::check_error(&e),
            }
        }
    }
}

#[test]
fn every_rest_seed_passes_the_fuzz_checks_and_most_are_scenes_that_predict() {
    let files = files("rest_json");
    let mut valid = 0;
    for (name, data) in &files {
        rest_json(data);
        if let Ok(req) = pedcast::wire::json::parse::<PredictRequest>(data) {
            valid += usize::from(pedcast::validate::validate(&req, &Default::default()).is_ok_and(|t| t.n() > 0));
        } else {
            assert!(name.starts_with("batch-") || name.starts_with("malformed") || name.starts_with("crash-"), "{name} does not parse");
        }
    }
    // The success path is where the resampling and selection code is: the fuzzer should start there.
    assert!(valid >= 5, "only {valid} seeds are scenes with pedestrians to predict");
}

#[test]
fn the_grpc_seeds_are_the_rest_seeds_as_messages_and_pass_the_fuzz_checks() {
    let want: BTreeMap<String, Vec<u8>> = files("rest_json")
        .iter()
        .filter_map(|(name, data)| {
            let req = pedcast::wire::json::parse::<PredictRequest>(data).ok()?;
            Some((name.replace(".json", ".pb"), grpc::from_core(&req, format!("seed-{name}")).encode_to_vec()))
        })
        .collect();
    let have = write_or_check(&want, &corpus("grpc_proto"), std::env::var_os("PEDCAST_WRITE_FUZZ_CORPUS").is_some());
    for (name, data) in &have {
        match pb::PredictRequest::decode(data.as_slice()) {
            // A message the wire refuses (a plan path of an odd count of numbers) is answered with that error.
            Ok(msg) => match grpc::to_core(msg) {
                Ok(req) => fuzz_checks::check_request(&req),
                Err(e) => fuzz_checks::check_error(&e),
            },
            Err(e) => assert!(name.starts_with("crash-"), "{name} does not decode: {e}"),
        }
    }
}

/// With `write`, writes the seeds `want` into `dir` and fails: comparing with what was just written would pass
/// whatever it holds, so a run that writes is not a check. Else fails unless `dir` holds `want` (and perhaps
/// more), and returns what it holds.
fn write_or_check(want: &BTreeMap<String, Vec<u8>>, dir: &Path, write: bool) -> BTreeMap<String, Vec<u8>> {
    if write {
        for (name, bytes) in want {
            std::fs::write(dir.join(name), bytes).expect("write");
        }
        panic!("wrote {} seeds to {}; run again without PEDCAST_WRITE_FUZZ_CORPUS to check them", want.len(), dir.display());
    }
    let have = files_in(dir);
    for (name, bytes) in want {
        assert_eq!(have.get(name), Some(bytes), "{}/{name} is stale: PEDCAST_WRITE_FUZZ_CORPUS=1 cargo test --test it fuzz_corpus", dir.display());
    }
    have
}

#[test]
#[should_panic(expected = "run again without PEDCAST_WRITE_FUZZ_CORPUS")]
fn a_run_that_writes_the_seeds_reports_a_failure_not_a_pass() {
    let dir = tempfile::tempdir().expect("tempdir");
    let want: BTreeMap<String, Vec<u8>> = [("a.pb".to_string(), vec![1, 2, 3])].into();
    write_or_check(&want, dir.path(), true);
}

#[test]
#[should_panic(expected = "is stale")]
fn a_seed_that_differs_from_the_rest_seed_is_stale() {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::write(dir.path().join("a.pb"), [9]).expect("write");
    write_or_check(&[("a.pb".to_string(), vec![1, 2, 3])].into(), dir.path(), false);
}
