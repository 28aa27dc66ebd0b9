//! The repository's citations resolve inside it: every `§n` the code and the docs cite is
//! a heading `## §n …` of `docs/model.md`, and no file points at a specification that
//! the repository does not hold.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The workspace root (this package lives in `tests/`).
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// Every `.rs`, `.md` and `.toml` file of the workspace, build output and hidden folders
/// left out.
fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if path.is_dir() {
            if name != "target" && !name.starts_with('.') {
                sources(&path, out);
            }
        } else if [".rs", ".md", ".toml"]
            .iter()
            .any(|ext| name.ends_with(ext))
        {
            out.push(path);
        }
    }
}

/// The section numbers of `docs/model.md`: its headings `## §n Title`.
fn sections(model: &str) -> BTreeSet<u32> {
    model
        .lines()
        .filter_map(|l| l.strip_prefix("## §"))
        .filter_map(|rest| {
            let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
            digits.parse().ok()
        })
        .collect()
}

/// The model sections a line cites: every `§n` except the paper's own sections
/// (`paper §4.1`, `Siwek 2024, §4`).
fn citations(line: &str) -> Vec<u32> {
    let mut out = Vec::new();
    for (at, _) in line.match_indices('§') {
        let before = line[..at].trim_end();
        if before.ends_with("paper") || before.ends_with("Paper") || before.ends_with("2024,") {
            continue;
        }
        let digits: String = line[at + '§'.len_utf8()..]
            .chars()
            .take_while(char::is_ascii_digit)
            .collect();
        if let Ok(n) = digits.parse() {
            out.push(n);
        }
    }
    out
}

#[test]
fn citations_are_parsed_as_the_model_or_the_paper() {
    assert_eq!(citations("(model.md §9, §10)"), vec![9, 10]);
    assert_eq!(
        citations("paper-circle (paper §4.1): abreast"),
        Vec::<u32>::new()
    );
    assert_eq!(
        citations("(Siwek 2024, §4) and `model.md §n`"),
        Vec::<u32>::new()
    );
    assert_eq!(
        sections("## §3 Base\n### §4 no\n## §12 Scenarios"),
        BTreeSet::from([3, 12])
    );
}

#[test]
fn every_section_cited_is_a_heading_of_docs_model_md() {
    let root = root();
    let model = std::fs::read_to_string(root.join("docs/model.md")).unwrap();
    let known = sections(&model);
    assert!(
        known.len() >= 16,
        "docs/model.md has sections §1…§16: {known:?}"
    );
    let mut files = Vec::new();
    sources(&root, &mut files);
    assert!(files.len() > 30, "found the sources: {}", files.len());
    let mut unresolved = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        for (k, line) in text.lines().enumerate() {
            for n in citations(line) {
                if !known.contains(&n) {
                    let at = file.strip_prefix(&root).unwrap_or(file).display();
                    unresolved.push(format!("{at}:{}: §{n}", k + 1));
                }
            }
        }
    }
    assert!(
        unresolved.is_empty(),
        "not a heading of docs/model.md:\n{}",
        unresolved.join("\n")
    );
}

#[test]
fn no_file_points_at_a_specification_outside_the_repository() {
    let root = root();
    let mut files = Vec::new();
    sources(&root, &mut files);
    let mut outside = Vec::new();
    // this file names the patterns it looks for
    for file in files.iter().filter(|f| !f.ends_with("tests/model_doc.rs")) {
        let text = std::fs::read_to_string(file).unwrap();
        for (k, line) in text.lines().enumerate() {
            let lower = line.to_lowercase();
            if ["spec.md", "spec §", "shared/golden", "reference material"]
                .iter()
                .any(|p| lower.contains(p))
            {
                let at = file.strip_prefix(&root).unwrap_or(file).display();
                outside.push(format!("{at}:{}: {}", k + 1, line.trim()));
            }
        }
    }
    assert!(
        outside.is_empty(),
        "cite docs/model.md instead:\n{}",
        outside.join("\n")
    );
}
