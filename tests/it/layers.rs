//! The layer check (`scripts/layers.py`, docs/architecture.md) passes on this tree and fails on copies of it
//! with an import that runs up a layer, a circle inside one unit, a circle in training/, a circle in the Python
//! client, and an oversized file.

use crate::common;

use std::path::Path;
use std::process::Command;

fn check(root: &Path) -> (bool, String) {
    let out = Command::new("python3").arg(common::root().join("scripts/layers.py")).arg("--root").arg(root).output().expect("run python3 scripts/layers.py");
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into_owned())
}

/// src/, training/pedcast_train/, the Python client's package and docs/architecture.md in a temporary folder.
fn copy_of_the_tree() -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("tempdir");
    let root = common::root();
    for sub in ["src", "training/pedcast_train", "clients/python/src/pedcast_client"] {
        copy_dir(&root.join(sub), &dir.path().join(sub));
    }
    std::fs::create_dir_all(dir.path().join("docs")).expect("mkdir docs");
    std::fs::copy(root.join("docs/architecture.md"), dir.path().join("docs/architecture.md")).expect("copy docs/architecture.md");
    dir
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for entry in std::fs::read_dir(from).expect("read_dir") {
        let path = entry.expect("entry").path();
        let name = path.file_name().expect("name");
        if path.is_dir() {
            if name != "__pycache__" {
                copy_dir(&path, &to.join(name));
            }
        } else if path.extension().is_some_and(|e| e == "rs" || e == "py") {
            std::fs::copy(&path, to.join(name)).expect("copy");
        }
    }
}

fn append(path: &Path, text: &str) {
    let mut s = std::fs::read_to_string(path).expect("read");
    s.push_str(text);
    std::fs::write(path, s).expect("write");
}

#[test]
fn the_tree_passes_the_layer_check() {
    let (ok, out) = check(&common::root());
    assert!(ok, "{out}");
}

#[test]
fn an_upward_import_fails_the_check() {
    let tree = copy_of_the_tree();
    append(&tree.path().join("src/engine/heap.rs"), "\nuse crate::predict::Predictor;\n");
    let (ok, out) = check(tree.path());
    assert!(!ok, "{out}");
    assert!(out.contains("engine::heap imports predict, a higher layer (core above engine)"), "{out}");
}

#[test]
fn a_cycle_inside_one_unit_fails_the_check() {
    let tree = copy_of_the_tree();
    // predict/mod.rs uses infer.rs; infer.rs reaching back for the Predictor closes a circle.
    append(&tree.path().join("src/predict/infer.rs"), "\n#[allow(unused)]\nuse super::Predictor;\n");
    let (ok, out) = check(tree.path());
    assert!(!ok, "{out}");
    assert!(out.contains("import cycle among predict, ") && out.contains("predict::infer"), "{out}");
}

#[test]
fn a_sideways_import_between_the_transports_fails_the_check() {
    let tree = copy_of_the_tree();
    append(&tree.path().join("src/http/v1.rs"), "\n#[allow(unused)]\nuse crate::grpc::status_of;\n");
    let (ok, out) = check(tree.path());
    assert!(!ok, "{out}");
    assert!(out.contains("http::v1 imports grpc, beside it in the layer adapters"), "{out}");
}

#[test]
fn a_cycle_in_training_fails_the_check() {
    let tree = copy_of_the_tree();
    append(&tree.path().join("training/pedcast_train/contract.py"), "\n\ndef _late():\n    from .train import main  # noqa: F401\n");
    let (ok, out) = check(tree.path());
    assert!(!ok, "{out}");
    assert!(out.contains("training: contract imports train, a higher layer"), "{out}");
}

#[test]
fn a_type_only_circle_in_the_python_client_fails_the_check() {
    let tree = copy_of_the_tree();
    // _client holds a Session; a Session naming the Client back, if only for its type, closes the circle.
    let typed = "\nfrom typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n    from ._client import Client  # noqa: F401\n";
    append(&tree.path().join("clients/python/src/pedcast_client/_session.py"), typed);
    let (ok, out) = check(tree.path());
    assert!(!ok, "{out}");
    assert!(out.contains("clients/python: import cycle among _client, _session"), "{out}");
}

#[test]
fn an_oversized_file_fails_the_check() {
    let tree = copy_of_the_tree();
    let path = tree.path().join("src/sampling.rs");
    let code = std::fs::read_to_string(&path).expect("read");
    std::fs::write(&path, "// filler\n".repeat(500) + &code).expect("write");
    let (ok, out) = check(tree.path());
    assert!(!ok, "{out}");
    assert!(out.contains("src/sampling.rs has") && out.contains("over 450"), "{out}");
}
