//! Helpers shared by the end-to-end tests of the `aftvo` binary.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A tiny AFT configuration (d 16, one layer each side) that trains in seconds.
pub const TINY_AFT: &str = "[model]\nd_model = 16\nd_ff = 32\nn_heads = 2\nencoder_layers = 1\ndecoder_layers = 1\n[train]\nepochs = 2\nwindows_per_epoch = 16\nbatch_size = 8\n";

/// Runs the binary.
pub fn aftvo(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_aftvo"))
        .args(args)
        .output()
        .expect("run aftvo")
}

/// Asserts success and returns stdout.
pub fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout.clone()).expect("UTF-8 output")
}

/// A path as a command-line argument.
pub fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}

/// `../shared/data/trajectories`, or `None` (with a message) in a user's clone; panics with
/// `CI=true`, where it must exist.
pub fn shared_trajectories() -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/trajectories");
    if d.is_dir() {
        return Some(d);
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("../shared is missing but CI=true");
    }
    eprintln!("skipping: ../shared not found");
    None
}

/// `../shared/data/<sub>`, or `None` (with a message) in a user's clone; panics with
/// `CI=true`, where it must exist.
pub fn shared_data(sub: &str) -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data")
        .join(sub);
    if d.is_dir() {
        return Some(d);
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("../shared/data/{sub} is missing but CI=true");
    }
    eprintln!("skipping: ../shared/data/{sub} not found");
    None
}

/// Asserts failure and returns stderr.
pub fn fails(out: &Output) -> String {
    assert!(
        !out.status.success(),
        "expected a failure, got: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The evo fixtures committed with aftvo-core.
pub fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../aftvo-core/tests/data/evo_cases")
}

/// Copies a directory tree.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for e in std::fs::read_dir(from).expect("read_dir") {
        let e = e.expect("entry");
        if e.path().is_dir() {
            copy_dir(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).expect("copy");
        }
    }
}

/// Every file under a directory.
pub fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(dir).expect("read_dir").flatten() {
        let p = e.path();
        if p.is_dir() {
            v.extend(walk(&p));
        } else {
            v.push(p);
        }
    }
    v
}
