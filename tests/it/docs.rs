//! The documentation and the tooling, read as files (no server): every page is in the index (docs/README.md or
//! README.md), no relative link is dead (the file exists, a `#anchor` is one of its headings), every `src/`,
//! `scripts/` and `tests/` path the docs and the comments name exists, every section of a README or of a docs/
//! page that a comment names is a heading there, and every make target is listed by `make help` (issue 42).
//! CHANGELOG.md is exempt: it keeps old paths on purpose.

use crate::common;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    common::root()
}

fn read(rel: &str) -> String {
    std::fs::read_to_string(root().join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

/// Files under `dir` (relative to the root) whose names end in one of `exts`, recursively, sorted.
fn files(dir: &str, exts: &[&str]) -> Vec<String> {
    fn walk(base: &Path, dir: &Path, exts: &[&str], out: &mut Vec<String>) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for entry in entries {
            let path = entry.expect("entry").path();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
            if path.is_dir() {
                // what builds and installs leave (git ignores them; a fresh clone has none)
                if !name.starts_with('.') && !["target", "__pycache__", "build", "dist"].contains(&name) && !name.ends_with(".egg-info") {
                    walk(base, &path, exts, out);
                }
            } else if exts.iter().any(|e| name.ends_with(e)) {
                out.push(path.strip_prefix(base).expect("under the root").to_string_lossy().into_owned());
            }
        }
    }
    let mut out = Vec::new();
    walk(&root(), &root().join(dir), exts, &mut out);
    out.sort();
    out
}

/// The markdown pages the index must reach: docs/*.md, bench/README.md and each client's README.
fn pages() -> Vec<String> {
    let mut pages: Vec<String> = files("docs", &[".md"]).into_iter().filter(|p| p != "docs/README.md").collect();
    pages.push("bench/README.md".into());
    pages.extend(files("clients", &["README.md"]).into_iter().filter(|p| p.matches('/').count() == 2));
    pages
}

/// The pages whose links are checked.
fn linking_pages() -> Vec<String> {
    let mut out = vec!["README.md".to_string(), "docs/README.md".to_string(), "models/README.md".to_string()];
    out.extend(pages());
    out
}

/// The text outside fenced code blocks, and outside inline code spans.
fn prose(md: &str) -> String {
    let mut out = String::new();
    let mut fenced = false;
    for line in md.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            out.push('\n');
            continue;
        }
        if !fenced {
            let mut code = false;
            for c in line.chars() {
                if c == '`' {
                    code = !code;
                } else if !code {
                    out.push(c);
                }
            }
        }
        out.push('\n');
    }
    out
}

/// The targets of the markdown links `[text](target)` of a page (text on one line or several).
fn links(md: &str) -> Vec<String> {
    let text = prose(md);
    let mut out = Vec::new();
    let mut rest = text.as_str();
    while let Some(i) = rest.find("](") {
        let after = &rest[i + 2..];
        let end = after.find(')').unwrap_or(after.len());
        let target = after[..end].split_whitespace().next().unwrap_or("");
        if !target.is_empty() {
            out.push(target.to_string());
        }
        rest = &after[end.min(after.len())..];
    }
    out
}

/// GitHub's anchor of a heading: lower case, spaces to hyphens, punctuation but hyphens and underscores dropped.
fn slug(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

/// The headings of a page (outside code), as written.
fn headings(md: &str) -> Vec<String> {
    let mut fenced = false;
    let mut out = Vec::new();
    for line in md.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
        } else if !fenced && line.starts_with('#') {
            let title = line.trim_start_matches('#');
            if title.starts_with(' ') {
                out.push(title.trim().replace('`', ""));
            }
        }
    }
    out
}

/// The anchors of a page: each heading's slug, a repeated one with `-1`, `-2`, … as GitHub numbers them.
fn anchors(md: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for h in headings(md) {
        let base = slug(&h);
        let mut anchor = base.clone();
        let mut n = 0;
        while out.contains(&anchor) {
            n += 1;
            anchor = format!("{base}-{n}");
        }
        out.insert(anchor);
    }
    out
}

/// `target` of a link on page `from`, as a path relative to the root (`..` resolved), and its anchor.
fn resolve(from: &str, target: &str) -> (String, Option<String>) {
    let (path, anchor) = match target.split_once('#') {
        Some((p, a)) => (p, Some(a.to_string())),
        None => (target, None),
    };
    if path.is_empty() {
        return (from.to_string(), anchor);
    }
    let mut parts: Vec<&str> = Path::new(from).parent().map(|p| p.to_str().unwrap_or("")).unwrap_or("").split('/').filter(|s| !s.is_empty()).collect();
    for seg in path.split('/') {
        match seg {
            "" | "." => {}
            ".." => {
                parts.pop();
            }
            s => parts.push(s),
        }
    }
    (parts.join("/"), anchor)
}

fn is_external(target: &str) -> bool {
    ["http://", "https://", "mailto:"].iter().any(|p| target.starts_with(p))
}

#[test]
fn every_page_is_linked_from_the_index() {
    let mut linked = BTreeSet::new();
    for index in ["README.md", "docs/README.md"] {
        for target in links(&read(index)).iter().filter(|t| !is_external(t)) {
            linked.insert(resolve(index, target).0);
        }
    }
    let unlinked: Vec<String> = pages().into_iter().filter(|p| !linked.contains(p)).collect();
    assert!(pages().len() >= 9, "too few pages found: {:?}", pages());
    assert!(unlinked.is_empty(), "pages linked from neither README.md nor docs/README.md: {unlinked:?}");
}

#[test]
fn no_relative_link_is_dead() {
    let mut dead = Vec::new();
    let mut checked = 0;
    for page in linking_pages() {
        for target in links(&read(&page)).iter().filter(|t| !is_external(t)) {
            checked += 1;
            let (path, anchor) = resolve(&page, target);
            if !root().join(&path).exists() {
                dead.push(format!("{page}: {target} (no file {path})"));
                continue;
            }
            if let Some(anchor) = anchor {
                if !path.ends_with(".md") {
                    dead.push(format!("{page}: {target} (an anchor into a file that is not markdown)"));
                } else if !anchors(&read(&path)).contains(&anchor) {
                    dead.push(format!("{page}: {target} (no heading of {path} has the anchor #{anchor})"));
                }
            }
        }
    }
    assert!(checked > 50, "only {checked} links checked");
    assert!(dead.is_empty(), "dead links:\n{}", dead.join("\n"));
}

/// The text of a file's comments: `//` comments of Rust (whole lines and trailing ones), `#` comments elsewhere;
/// a script's, the Makefile's and Cargo.toml's whole text, where paths in code must exist as well.
fn comment_text(rel: &str) -> String {
    let text = read(rel);
    if !rel.ends_with(".rs") {
        return text;
    }
    let mut out = String::new();
    for line in text.lines() {
        let trimmed = line.trim_start();
        let comment = if trimmed.starts_with("//") { Some(trimmed) } else { line.find(" // ").map(|i| &line[i + 1..]) };
        if let Some(c) = comment {
            out.push_str(c.trim_start_matches('/').trim_start_matches('!'));
        }
        out.push('\n');
    }
    out
}

fn is_path_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || "_./-".contains(c)
}

/// The `src/…`, `scripts/…` and `tests/…` paths a text names: at a word's start (not inside another path such
/// as `clients/python/src/`), up to the first character no path has; globs and templates (`*`, `<subject>`, `…`,
/// `$VAR`, `{a,b}`) are skipped, and a sentence's last full stop or a trailing hyphen is not part of the path.
fn named_paths(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let chars: Vec<(usize, char)> = text.char_indices().collect();
    for (k, &(i, _)) in chars.iter().enumerate() {
        let rest = &text[i..];
        if !["src/", "scripts/", "tests/"].iter().any(|p| rest.starts_with(p)) {
            continue;
        }
        if k > 0 && is_path_char(chars[k - 1].1) {
            continue;
        }
        let end = rest.find(|c: char| !is_path_char(c)).unwrap_or(rest.len());
        let next = rest[end..].chars().next();
        if matches!(next, Some('*' | '<' | '{' | '$' | '…' | '[')) {
            continue;
        }
        let path = rest[..end].trim_end_matches(['.', '-', ',']);
        if path.contains("..") {
            continue;
        }
        out.push(path.to_string());
    }
    out
}

/// Where paths are named: the docs (README.md, docs/, each client's README, models/README.md, the first 10 lines
/// of each bench/*.md: the command that wrote it), and the comments of src/, tests/, scripts/, the Makefile and
/// Cargo.toml.
fn naming_files() -> Vec<(String, String)> {
    let mut out: Vec<(String, String)> = linking_pages().into_iter().map(|p| (p.clone(), read(&p))).collect();
    for page in files("bench", &[".md"]) {
        if page != "bench/README.md" {
            let head: Vec<String> = read(&page).lines().take(10).map(str::to_string).collect();
            out.push((page, head.join("\n")));
        }
    }
    for rel in files("src", &[".rs"]).into_iter().chain(files("tests", &[".rs"])) {
        out.push((rel.clone(), comment_text(&rel)));
    }
    for rel in files("scripts", &[".sh", ".py", ".lua"]) {
        out.push((rel.clone(), comment_text(&rel)));
    }
    for rel in ["Makefile", "Cargo.toml"] {
        out.push((rel.to_string(), comment_text(rel)));
    }
    out
}

#[test]
fn every_path_the_docs_and_comments_name_exists() {
    let mut missing = Vec::new();
    let mut checked = 0;
    for (file, text) in naming_files() {
        for path in named_paths(&text) {
            checked += 1;
            if !root().join(&path).exists() {
                missing.push((file.clone(), path));
            }
        }
    }
    let stale: Vec<String> = missing.iter().map(|(f, p)| format!("{f}: {p}")).collect();
    assert!(checked > 300, "only {checked} paths checked");
    assert!(stale.is_empty(), "paths named that do not exist (CHANGELOG.md excepted):\n{}", stale.join("\n"));
}

/// The files whose comments may name a README's section: the code and the configuration.
fn commenting_files() -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for dir in ["src", "tests", "examples", "benches", "fuzz/src"] {
        out.extend(files(dir, &[".rs"]));
    }
    out.extend(files("scripts", &[".sh", ".py", ".lua"]));
    out.extend(files("docker", &[".sh", ".py", ".yaml", ".conf", "Dockerfile", ".cfg"]));
    out.extend(files("proto", &[".proto"]));
    out.extend(files("clients", &[".py"]));
    out.extend(["Makefile", "Cargo.toml", "fuzz/Cargo.toml", ".cargo/config.toml", ".ci/run"].map(String::from));
    out
}

/// `(document, section)` for each reference of a text to a README's section, or to a page's of docs/: the name
/// (README, README.md or docs/PAGE.md, perhaps with 's), a comma and a space or a space, perhaps a parenthesis,
/// then the quoted title; a line break may fall anywhere between (comments wrap). A bare README is the one nearest
/// to the file: its own folder's, else a parent's.
fn section_refs(file: &str, text: &str) -> Vec<(String, String)> {
    let flat: String = text.split_whitespace().map(|w| w.trim_start_matches(['#', '/', '!'])).filter(|w| !w.is_empty()).collect::<Vec<_>>().join(" ");
    let mut out = Vec::new();
    let mut at = 0;
    while let Some(i) = flat[at..].find(['R', 'd']).map(|i| at + i) {
        at = i + 1;
        let rest = &flat[i..];
        let inside_a_path = i > 0 && is_path_char(flat[..i].chars().last().unwrap_or(' '));
        let (doc, len) = if rest.starts_with("README") && !inside_a_path {
            (nearest_readme(file), if rest.starts_with("README.md") { 9 } else { 6 })
        } else if let Some(page) = rest.strip_prefix("docs/").and_then(|r| r.split_once(".md")).map(|(p, _)| p) {
            if inside_a_path || !page.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
                continue;
            }
            (format!("docs/{page}.md"), 5 + page.len() + 3)
        } else {
            continue;
        };
        // A separator, then the quote: `README"` is the end of a string, not a reference.
        let after = rest[len..].strip_prefix("'s").unwrap_or(&rest[len..]);
        let Some(after) = after.strip_prefix(", ").or_else(|| after.strip_prefix(' ')) else { continue };
        let after = after.strip_prefix('(').unwrap_or(after);
        if let Some(quoted) = after.strip_prefix('"') {
            if let Some(end) = quoted.find('"') {
                out.push((doc, quoted[..end].to_string()));
            }
        }
    }
    out
}

fn nearest_readme(file: &str) -> String {
    let mut dir = Path::new(file).parent();
    while let Some(d) = dir {
        let candidate = d.join("README.md");
        if root().join(&candidate).is_file() {
            return candidate.to_string_lossy().into_owned();
        }
        dir = d.parent();
    }
    "README.md".to_string()
}

#[test]
fn every_readme_section_a_comment_names_is_a_heading_there() {
    let mut wrong = Vec::new();
    let mut checked = 0;
    for file in commenting_files() {
        let text = if file.ends_with(".rs") { comment_text(&file) } else { read(&file) };
        for (doc, title) in section_refs(&file, &text) {
            checked += 1;
            let found = root().join(&doc).is_file() && headings(&read(&doc)).iter().any(|h| h.starts_with(&title));
            if !found {
                wrong.push((file.clone(), format!("{doc}, \"{title}\"")));
            }
        }
    }
    let stale: Vec<String> = wrong.iter().map(|(f, r)| format!("{f}: {r}")).collect();
    assert!(checked > 20, "only {checked} section references found");
    assert!(stale.is_empty(), "sections named in comments that are no heading of that document:\n{}", stale.join("\n"));
}

/// The Makefile's targets: the names before `:` at a line's start (not `:=` assignments, not file targets).
fn make_targets(makefile: &str) -> Vec<String> {
    makefile
        .lines()
        .filter_map(|l| l.split_once(':').filter(|(_, rest)| !rest.starts_with('=')).map(|(name, _)| name))
        .filter(|name| !name.is_empty() && name.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-'))
        .map(str::to_string)
        .collect()
}

#[test]
fn make_help_lists_every_target_and_phony_names_only_targets() {
    let makefile = read("Makefile");
    let targets = make_targets(&makefile);
    let phony: Vec<&str> = makefile.lines().find_map(|l| l.strip_prefix(".PHONY:")).expect("a .PHONY line").split_whitespace().collect();
    let dead: Vec<&&str> = phony.iter().filter(|p| !targets.iter().any(|t| t == *p)).collect();
    assert!(dead.is_empty(), ".PHONY names targets that do not exist: {dead:?}");
    let undeclared: Vec<&String> = targets.iter().filter(|t| !phony.contains(&t.as_str())).collect();
    assert!(undeclared.is_empty(), "targets missing from .PHONY: {undeclared:?}");
    let out = std::process::Command::new("make").args(["--no-print-directory", "-s", "help"]).current_dir(root()).output().expect("run make help");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let help = String::from_utf8_lossy(&out.stdout);
    let listed: Vec<&str> = help.lines().filter_map(|l| l.split_whitespace().next()).collect();
    let unlisted: Vec<&String> = targets.iter().filter(|t| !listed.contains(&t.as_str())).collect();
    assert!(targets.len() >= 30, "too few targets found: {targets:?}");
    assert!(unlisted.is_empty(), "targets without a `## ` line, so missing from make help: {unlisted:?}");
    assert!(help.lines().all(|l| l.split_whitespace().count() >= 3), "a target listed without its line:\n{help}");
}

#[test]
fn the_readme_stays_short() {
    let lines = read("README.md").lines().count();
    assert!(lines <= 300, "README.md has {lines} lines: move a subject into docs/ (docs/README.md is the index)");
}

/// The helpers above, on examples whose answers are known.
#[test]
fn the_parsers_of_this_file_read_what_they_should() {
    assert_eq!(slug("Conflicts: will this pedestrian be in my path"), "conflicts-will-this-pedestrian-be-in-my-path");
    assert_eq!(slug("Open Inference Protocol (KServe V2)"), "open-inference-protocol-kserve-v2");
    assert_eq!(resolve("docs/api.md", "../README.md#try-it"), ("README.md".to_string(), Some("try-it".to_string())));
    assert_eq!(resolve("docs/api.md", "#grpc"), ("docs/api.md".to_string(), Some("grpc".to_string())));
    assert_eq!(links("a [b](x.md) `[c](y.md)` [d\ne](z.md#f)\n```\n[g](h.md)\n```\n"), vec!["x.md", "z.md#f"]);
    let named = named_paths("see `src/serve/admission.rs`, clients/python/src/x.py, tests/it/<subject>.rs, src/**/*.rs and scripts/layers.py.");
    assert_eq!(named, vec!["src/serve/admission.rs", "scripts/layers.py"]);
    let refs = section_refs("tests/it/x.rs", "// the fast loop (README, \"Tests\"), README's\n// \"Memory\" section, (docs/api.md, \"gRPC\")");
    let want = [("README.md", "Tests"), ("README.md", "Memory"), ("docs/api.md", "gRPC")].map(|(d, t)| (d.to_string(), t.to_string()));
    assert_eq!(refs, want.to_vec());
    assert_eq!(make_targets("a: b ## x\nB := 1\n$(X): y\nc-d:\n\ttouch $@\n"), vec!["a", "c-d"]);
}
