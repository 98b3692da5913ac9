//! The shell commands of the README's "Try it" and "API in brief" sections, and of the pages their text moved to
//! (docs/api.md, clients/sumo/README.md), run as written against a real server on free ports: a newcomer copies
//! them, so a command that stops working fails here rather than for them. Only the addresses are changed
//! (`localhost:8080` and `:50051` to the test server's), and `target/release/pedcast` is the binary under test,
//! `cargo run --example NAME --` the example `cargo test` built. What runs elsewhere is checked to be that and not
//! run twice: the SUMO bridge (tests/it/sumo.rs) and the environment `make test` makes. Needs curl, jq and
//! `.venv-examples` (grpcio, grpcurl; `make test` creates it).

use crate::common;

use std::process::Command;

use common::*;

/// The fenced `sh` blocks between the heading `## {title}` and the next `## ` heading.
fn shell_blocks(readme: &str, title: &str) -> Vec<String> {
    let start = readme.find(&format!("\n## {title}\n")).unwrap_or_else(|| panic!("README has no section {title:?}"));
    let section = &readme[start + 1..];
    let section = &section[..section[3..].find("\n## ").map_or(section.len(), |i| i + 3)];
    blocks(section)
}

/// Every fenced `sh` block of a text.
fn blocks(text: &str) -> Vec<String> {
    text.split("```sh\n").skip(1).map(|b| b[..b.find("```").expect("closed block")].to_string()).collect()
}

/// The pages whose every `sh` block runs here beside the README's two sections: the text that moved out of them.
const PAGES: &[&str] = &["docs/api.md", "clients/sumo/README.md"];

/// The examples a command may run with `cargo run --example NAME --`: the binaries `cargo test` built.
const EXAMPLES: &[&str] = &["grpc_client", "fleet_session"];

/// One command per line, a line ending in `|` continued on the next.
fn commands(block: &str) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    let mut continued = false;
    for line in block.lines().filter(|l| !l.trim().is_empty()) {
        match out.last_mut() {
            Some(last) if continued => *last = format!("{last}\n{line}"),
            _ => out.push(line.to_string()),
        }
        continued = line.trim_end().ends_with('|');
    }
    out
}

#[test]
fn the_readme_commands_run() {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let server = Server::start(&[]);
    let http = server.base.trim_start_matches("http://").to_string();
    let grpc = server.grpc.trim_start_matches("http://").to_string();
    let mut all: Vec<String> = ["Try it", "API in brief"].iter().flat_map(|t| shell_blocks(&readme, t)).flat_map(|b| commands(&b)).collect();
    assert!(all.len() >= 10, "found only {} commands in the README: {all:?}", all.len());
    for page in PAGES {
        let text = std::fs::read_to_string(root().join(page)).unwrap_or_else(|e| panic!("{page}: {e}"));
        let found: Vec<String> = blocks(&text).iter().flat_map(|b| commands(b)).collect();
        assert!(!found.is_empty(), "{page} has no sh command");
        all.extend(found);
    }
    let mut ran = 0;
    for command in &all {
        // What another test runs already, or `make test` itself, is held to that and not run twice here.
        if command.contains("# make test does this") {
            assert!(command.contains(".venv-examples/bin/pip install -r examples/requirements.txt"), "{command}: what make test does is not known here");
            let makefile = std::fs::read_to_string(root().join("Makefile")).unwrap();
            assert!(
                makefile.contains(".venv-examples/bin/python -m pip install --quiet -r examples/requirements.txt"),
                "make venv-examples no longer installs examples/requirements.txt"
            );
            continue;
        }
        if let Some(flags) = command.strip_prefix(".venv-sumo/bin/python clients/sumo/bridge.py ") {
            // tests/it/sumo.rs runs the bridge for the same 60 simulated seconds (and --seed 1 --json to read it)
            let flags = flags.replace("127.0.0.1:50051", "TARGET");
            assert!(
                super::sumo::BRIDGE_FLAGS.join(" ").starts_with(flags.trim()),
                "{command}: not what tests/it/sumo.rs runs ({:?})",
                super::sumo::BRIDGE_FLAGS
            );
            continue;
        }
        let mut line = command
            .replace("localhost:8080", &http)
            .replace("localhost:50051", &grpc)
            .replace("127.0.0.1:50051", &grpc)
            .replace("target/release/pedcast", bin());
        // the examples cargo test built beside this binary, not a build of their own
        for name in EXAMPLES {
            line = line.replace(&format!("cargo run --example {name} --"), &example(name).to_string_lossy());
        }
        assert!(!line.contains("cargo run"), "{command}: an example this test does not know (EXAMPLES)");
        ran += 1;
        let out = Command::new("bash").args(["-o", "pipefail", "-c", &line]).current_dir(root()).output().expect("run bash");
        let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        let said = format!("{command}\nexit {:?}\nstdout:\n{stdout}\nstderr:\n{stderr}", out.status.code());
        if command.contains("# fails") {
            // grpcurl prints the details only when reflection describes their types (google/rpc/error_details.proto).
            assert!(!out.status.success(), "{said}");
            assert!(stderr.contains("google.rpc.ErrorInfo") && stderr.contains("insufficient_history") && stderr.contains("google.rpc.BadRequest"), "{said}");
            assert!(!stderr.contains("not recognized"), "{said}");
        } else {
            assert!(out.status.success(), "{said}");
            // jq prints null for a field that is not there: an answer that changed shape, or an error body.
            assert!(!stdout.trim().is_empty(), "{said}");
            assert!(!stdout.contains("null"), "{said}");
        }
    }
    assert!(ran >= 15, "ran only {ran} commands");
}

/// The Needs line of the README ("Two commands on a fresh machine") names every Debian package
/// `scripts/system-packages.sh` installs for the tests, and no package it does not.
#[test]
fn the_needs_line_lists_the_system_packages_of_the_tests() {
    let out = Command::new("bash").arg(root().join("scripts/system-packages.sh")).args(["list", "test"]).output().expect("run the script");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let packages: Vec<String> = String::from_utf8_lossy(&out.stdout).lines().map(str::to_string).collect();
    assert!(packages.len() >= 5, "{packages:?}");
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let needs = readme.split("\nNeeds: ").nth(1).and_then(|s| s.split("\n\n").next()).expect("a Needs: paragraph");
    let listed =
        needs.split("Debian packages").nth(1).and_then(|s| s.split(" (`scripts/system-packages.sh").next()).expect("the Debian packages of the Needs line");
    let named: Vec<&str> = listed.split('`').skip(1).step_by(2).collect();
    assert_eq!(named, packages, "the README's Needs line against `scripts/system-packages.sh list test`");
}
