//! The command line: help, usage errors (exit 2), runtime errors (exit 1), success.

mod common;

use std::process::Command;

use common::TempDir;

fn swindepth(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_swindepth")).args(args).output().expect("run swindepth")
}

#[test]
fn help_lists_the_options() {
    let out = swindepth(&["synth", "--help"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for opt in ["--out", "--seed", "--drives", "--frames", "--width", "--height"] {
        assert!(text.contains(opt), "help misses {opt}");
    }
}

#[test]
fn usage_errors_exit_2_with_a_message() {
    for args in
        [&["synth"][..], &["synth", "--out", "x", "--bogus"], &["synth", "--out", "x", "--drives", "many"], &["nope"]]
    {
        let out = swindepth(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(!out.stderr.is_empty());
    }
}

#[test]
fn bad_values_exit_1_naming_the_option() {
    let dir = TempDir::new("cli-bad");
    let out_dir = dir.0.join("w");
    let out = swindepth(&["synth", "--out", out_dir.to_str().unwrap(), "--drives", "1"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--drives"));
    assert!(!out_dir.exists(), "a failed run left output behind");
}

#[test]
fn unwritable_output_is_a_runtime_error() {
    let dir = TempDir::new("cli-file");
    let file = dir.0.join("file");
    std::fs::write(&file, b"x").unwrap();
    let out = swindepth(&["synth", "--out", file.join("sub").to_str().unwrap(), "--drives", "2", "--frames", "3"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("error:") && err.contains("file"), "{err}");
}

#[test]
fn synth_runs() {
    let dir = TempDir::new("cli-ok");
    let out = swindepth(&[
        "synth",
        "--out",
        dir.0.to_str().unwrap(),
        "--drives",
        "2",
        "--frames",
        "3",
        "--width",
        "64",
        "--height",
        "32",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(dir.0.join("splits/test_files.txt").exists());
}

#[test]
fn info_json_has_the_parameter_counts() {
    let out = swindepth(&["info", "--model", "swindepth", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(v["encoder"].as_u64(), Some(21_729_976));
    assert_eq!(v["depth_decoder"].as_u64(), Some(3_420_420));
    assert_eq!(v["depth_total"].as_u64(), Some(25_150_396));
    assert_eq!(v["pose"].as_u64(), Some(12_500_492));
    assert_eq!(v["config"]["encoder"]["depths"], serde_json::json!([2, 2, 18, 2]));
    let out = swindepth(&["info", "--model", "monodepth2-r18", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(v["depth_total"].as_u64(), Some(14_329_236));
    assert_eq!(swindepth(&["info", "--model", "vgg"]).status.code(), Some(2));
}
