//! Bad input gets one clear line and exit code 2, never a panic.

use integration::{bin_dir, group_proc, temp_dir};

fn fails_with(args: &[&str]) -> (i32, String) {
    let out = group_proc().args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "{stderr}");
    (out.status.code().unwrap_or(-1), stderr)
}

#[test]
fn a_malformed_scenario_file_names_line_and_column() {
    let dir = temp_dir("malformed");
    let file = dir.join("bad.toml");
    std::fs::write(
        &file,
        "name = \"bad\"\ndt_s = 0.01\n[trajectory\nkind = \"line\"\n",
    )
    .unwrap();
    let (code, err) = fails_with(&["run", "--scenario", file.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("bad.toml:3:"), "{err}");
}

#[test]
fn an_unknown_scenario_name_is_refused_with_the_names_that_exist() {
    let (code, err) = fails_with(&["run", "--scenario", "paper-square"]);
    assert_eq!(code, 2, "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("paper-square") && err.contains("paper-circle"),
        "{err}"
    );
}

#[test]
fn an_out_of_range_value_names_the_field_and_what_is_valid() {
    let dir = temp_dir("range");
    let file = dir.join("range.toml");
    let text = include_str!("../scenarios/paper-circle.toml").replace("dt_s = 0.01", "dt_s = -1.0");
    std::fs::write(&file, text).unwrap();
    let (code, err) = fails_with(&["run", "--scenario", file.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("dt_s = -1") && err.contains("0.0001..=0.1"),
        "{err}"
    );
}

#[test]
fn a_missing_sibling_binary_says_how_to_build_it() {
    let dir = temp_dir("lonely");
    let lonely = dir.join("group_proc");
    std::fs::copy(bin_dir().join("group_proc"), &lonely).unwrap();
    let out = std::process::Command::new(&lonely)
        .args(["run"])
        // an installed plant_proc on PATH would be found (and used)
        .env("PATH", "/nonexistent")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("plant_proc not found")
            && err.contains("cargo build --release")
            && err.contains("cargo install --path plant_proc"),
        "{err}"
    );
}
