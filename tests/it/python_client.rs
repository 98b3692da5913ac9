//! The Python client library `clients/python` (`pedcast_client`), installed into an empty `.venv-client` by `make
//! venv-client` from the wheel `python -m build` makes of its sdist (target/python-client/dist), tested by its own
//! pytest suite
//! (`clients/python/tests`) against the real server started here: models, predict against REST, PredictStream,
//! sessions and their online scores, and, on servers pytest starts itself from this binary, a stream and a session
//! across a SIGKILL and a restart on the same port. The suite also checks that the committed stubs are what
//! proto/ gives.

use crate::common;

use std::process::Command;

use common::*;

#[test]
fn python_client_suite_passes_against_the_server() {
    let py = root().join(".venv-client/bin/python");
    assert!(py.is_file(), "{} is missing: run `make venv-client` (make test does)", py.display());
    // every shipped model: the suite checks that `Client.models` lists them all
    let server = Server::start_shipped(&[]);
    let linear = linear_only_models();
    let out = Command::new(&py)
        .args(["-m", "pytest", "clients/python/tests", "-q", "-p", "no:cacheprovider"])
        .current_dir(root())
        .env("PEDCAST_GRPC_TARGET", server.grpc.trim_start_matches("http://"))
        .env("PEDCAST_HTTP_URL", &server.base)
        .env("PEDCAST_BIN", bin())
        .env("PEDCAST_ORT_LIB", ort_lib())
        .env("PEDCAST_LINEAR_MODELS", linear.path())
        .output()
        .expect("run pytest");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{}", stdout.lines().last().unwrap_or_default());
    assert!(out.status.success(), "pytest clients/python/tests failed ({:?}):\n{stdout}\n{stderr}", out.status);
    assert!(!stdout.contains("skipped"), "nothing may be skipped:\n{stdout}");
}
