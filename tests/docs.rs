//! The docs as a newcomer follows them (issue 30): README.md and every page under docs/.
//!
//! - Every command line (in `sh` blocks, and inline code that starts with a binary's name)
//!   names a subcommand the binary has and only flags that subcommand's `--help` lists; a
//!   `cargo test --test X` or `cargo bench --bench X` names a target that exists.
//! - Every relative link points at a file that exists, and a `#anchor` at a heading there.
//! - Every TOML snippet passes `fisheye-mocap check`: a whole config as it is, a fragment merged
//!   into `config/paper-lab.toml` (tables key by key, a `[[cameras]]` entry into the camera of
//!   its name), with the files it names provided by the test; a `# pattern.toml` snippet as the
//!   config's `[pattern]`.
//! - Every reason the status line can give for "no fix" is explained in docs/troubleshooting.md.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

use fisheye_mocap::pipeline::{CameraStats, FusionStats};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// README.md and docs/**/*.md.
fn pages() -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        let mut entries: Vec<_> = std::fs::read_dir(dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        entries.sort();
        for p in entries {
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|x| x == "md") {
                out.push(p);
            }
        }
    }
    let mut out = vec![root().join("README.md")];
    walk(&root().join("docs"), &mut out);
    out
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn rel(p: &Path) -> String {
    p.strip_prefix(root()).unwrap_or(p).display().to_string()
}

/// A fenced block: its info string, first line number and text.
struct Block {
    lang: String,
    line: usize,
    text: String,
}

/// The fenced blocks of a page, and its prose (the lines outside them) with line numbers.
fn split(text: &str) -> (Vec<Block>, Vec<(usize, String)>) {
    let (mut blocks, mut prose) = (Vec::new(), Vec::new());
    let mut open: Option<Block> = None;
    for (i, line) in text.lines().enumerate() {
        let t = line.trim_start();
        if let Some(info) = t.strip_prefix("```") {
            match open.take() {
                Some(b) => blocks.push(b),
                None => {
                    open = Some(Block {
                        lang: info.trim().to_string(),
                        line: i + 2,
                        text: String::new(),
                    })
                }
            }
        } else if let Some(b) = open.as_mut() {
            b.text.push_str(line);
            b.text.push('\n');
        } else {
            prose.push((i + 1, line.to_string()));
        }
    }
    (blocks, prose)
}

// ------------------------------------------------------------------------------------------
// Command lines

/// The binaries a doc's command may run, by the name a user types.
fn binary(name: &str) -> Option<PathBuf> {
    let main = PathBuf::from(env!("CARGO_BIN_EXE_fisheye-mocap"));
    match name {
        "fisheye-mocap" => Some(main),
        // Built beside it by the workspace's test command (the harness's own tests need it).
        "fisheye-mocap-sitl" => Some(main.with_file_name("fisheye-mocap-sitl")),
        _ => None,
    }
}

/// A command line's words after the prompt, environment and wrappers; comments dropped.
fn words(line: &str) -> Vec<String> {
    let line = match line.find(" #") {
        Some(i) => &line[..i],
        None => line,
    };
    let mut w: Vec<String> = line
        .split_whitespace()
        .map(|s| {
            s.trim_matches(|c| c == '`' || c == '[' || c == ']')
                .to_string()
        })
        .filter(|s| !s.is_empty() && s != "..." && s != "$")
        .collect();
    // VAR=value prefixes, sudo, chrt -f N, nice -n N.
    loop {
        match w.first().map(String::as_str) {
            Some(s) if s.contains('=') && !s.starts_with('-') => {
                w.remove(0);
            }
            Some("sudo") => {
                w.remove(0);
            }
            Some("chrt") | Some("nice") => {
                w.drain(..3.min(w.len()));
            }
            _ => break,
        }
    }
    w
}

/// The binary and its arguments a command line runs, if it runs one of ours.
fn our_command(w: &[String]) -> Option<(String, Vec<String>)> {
    let first = w.first()?;
    let name = first.rsplit('/').next().unwrap_or(first);
    if binary(name).is_some() {
        return Some((name.to_string(), w[1..].to_vec()));
    }
    if first == "cargo" && w.get(1).map(String::as_str) == Some("run") {
        let dash = w.iter().position(|s| s == "--")?;
        let sitl = w[..dash].iter().any(|s| s == "fisheye-mocap-sitl");
        let name = if sitl {
            "fisheye-mocap-sitl"
        } else {
            "fisheye-mocap"
        };
        return Some((name.to_string(), w[dash + 1..].to_vec()));
    }
    None
}

/// `--help` of a binary's subcommand chain: its text, or the error.
fn help(bin: &str, chain: &[String]) -> Result<String, String> {
    let exe = binary(bin).ok_or_else(|| format!("no binary {bin}"))?;
    if !exe.is_file() {
        return Err(format!(
            "{} is not built: cargo build -p fisheye-mocap-sitl (the workspace's test command builds it)",
            exe.display()
        ));
    }
    let out = Command::new(&exe)
        .args(chain)
        .arg("--help")
        .output()
        .map_err(|e| format!("{}: {e}", exe.display()))?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).into_owned())
    }
}

/// The subcommands a `--help` lists under "Commands:".
fn subcommands(help: &str) -> BTreeSet<String> {
    help.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next().map(str::to_string))
        .collect()
}

/// The flags a `--help` lists (long and short).
fn flags(help: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for word in help.split(|c: char| c.is_whitespace() || c == ',' || c == '[' || c == ']') {
        let w = word.split(['=', '<']).next().unwrap_or("");
        let long = w.starts_with("--")
            && w.len() > 2
            && w[2..]
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-');
        let short = w.len() == 2 && w.starts_with('-') && w.as_bytes()[1].is_ascii_alphabetic();
        if long || short {
            out.insert(w.to_string());
        }
    }
    out
}

/// What is wrong with one command of ours, if anything.
fn check_command(bin: &str, args: &[String]) -> Result<(), String> {
    let mut chain = Vec::new();
    let mut text = help(bin, &chain)?;
    // Walk down the subcommands.
    loop {
        let subs = subcommands(&text);
        if subs.is_empty() {
            break;
        }
        match args.get(chain.len()) {
            Some(a) if subs.contains(a) => {
                chain.push(a.clone());
                text = help(bin, &chain)?;
            }
            Some(a) if !a.starts_with('-') => {
                return Err(format!("{bin} {} has no subcommand {a:?}", chain.join(" ")));
            }
            _ => break,
        }
    }
    let known = flags(&text);
    for a in &args[chain.len()..] {
        if a == "--" {
            break;
        }
        if !a.starts_with('-') || a.len() < 2 || a.as_bytes()[1].is_ascii_digit() {
            continue; // a value, or a negative number
        }
        let flag = a.split('=').next().unwrap_or(a);
        if !known.contains(flag) {
            return Err(format!(
                "{bin} {}: no flag {flag} (it has {})",
                chain.join(" "),
                known.iter().cloned().collect::<Vec<_>>().join(" ")
            ));
        }
    }
    Ok(())
}

/// `cargo test --test X` and `cargo bench --bench X`: the targets exist.
fn check_cargo(w: &[String]) -> Result<(), String> {
    for (i, a) in w.iter().enumerate() {
        let dirs: &[&str] = match a.as_str() {
            "--test" => &["tests", "sitl/tests"],
            "--bench" => &["benches", "sitl/benches"],
            _ => continue,
        };
        let Some(name) = w.get(i + 1) else {
            return Err(format!("{a} without a name"));
        };
        if !dirs
            .iter()
            .any(|d| root().join(d).join(format!("{name}.rs")).is_file())
        {
            return Err(format!("{a} {name}: no such target in {dirs:?}"));
        }
    }
    Ok(())
}

/// Every command line of a page: (line number, words).
fn command_lines(text: &str) -> Vec<(usize, Vec<String>)> {
    let (blocks, prose) = split(text);
    let mut out = Vec::new();
    for b in blocks
        .iter()
        .filter(|b| matches!(b.lang.as_str(), "sh" | "bash" | "console" | "shell"))
    {
        let mut joined = String::new();
        let mut start = b.line;
        for (i, line) in b.text.lines().enumerate() {
            if joined.is_empty() {
                start = b.line + i;
            }
            let l = line.trim();
            if let Some(head) = l.strip_suffix('\\') {
                joined.push_str(head);
                joined.push(' ');
                continue;
            }
            joined.push_str(l);
            let w = words(&joined);
            if !w.is_empty() {
                out.push((start, w));
            }
            joined.clear();
        }
    }
    // Inline code in prose that starts with a binary's name or `cargo`.
    for (n, line) in prose {
        for (i, span) in line.split('`').enumerate() {
            if i % 2 == 1 {
                let w = words(span);
                let runs_ours = w
                    .first()
                    .is_some_and(|f| binary(f.rsplit('/').next().unwrap_or(f)).is_some());
                let cargo = w.first().is_some_and(|f| f == "cargo") && w.len() > 2;
                if runs_ours || cargo {
                    out.push((n, w));
                }
            }
        }
    }
    out
}

#[test]
fn every_command_line_in_the_docs_exists_with_its_flags() {
    let mut bad = Vec::new();
    let mut checked = 0;
    for page in pages() {
        for (n, w) in command_lines(&read(&page)) {
            let result = match our_command(&w) {
                Some((bin, args)) => check_command(&bin, &args),
                None if w[0] == "cargo" => check_cargo(&w),
                None => continue,
            };
            checked += 1;
            if let Err(e) = result {
                bad.push(format!("{}:{n}: `{}`: {e}", rel(&page), w.join(" ")));
            }
        }
    }
    assert!(
        checked > 40,
        "only {checked} command lines found: the parser lost them"
    );
    assert!(
        bad.is_empty(),
        "{} bad command lines:\n{}",
        bad.len(),
        bad.join("\n")
    );
}

#[test]
fn the_command_checker_catches_a_missing_flag_and_subcommand() {
    let w = |s: &str| words(s);
    let (bin, args) = our_command(&w("fisheye-mocap run --config c.toml --dry-run")).unwrap();
    assert_eq!(check_command(&bin, &args), Ok(()));
    let (bin, args) = our_command(&w("fisheye-mocap run --config c.toml --fly")).unwrap();
    assert!(check_command(&bin, &args).is_err());
    let (bin, args) = our_command(&w("fisheye-mocap calibrate bogus a.png")).unwrap();
    assert!(check_command(&bin, &args).is_err());
    let (bin, args) = our_command(&w(
        "cargo run --release -p fisheye-mocap-sitl -- run sitl/scenarios/paper.toml --warp",
    ))
    .unwrap();
    assert_eq!(bin, "fisheye-mocap-sitl");
    assert!(check_command(&bin, &args).is_err());
    assert!(check_cargo(&w("cargo test --test no_such_test")).is_err());
    assert_eq!(check_cargo(&w("cargo bench --bench latency")), Ok(()));
}

// ------------------------------------------------------------------------------------------
// Links

/// GitHub's anchor of a heading.
fn slug(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter(|c| c.is_alphanumeric() || *c == ' ' || *c == '-' || *c == '_')
        .map(|c| if c == ' ' { '-' } else { c })
        .collect()
}

fn anchors(text: &str) -> BTreeSet<String> {
    let (_, prose) = split(text);
    prose
        .iter()
        .filter_map(|(_, l)| {
            let h = l.trim_start_matches('#');
            (l.starts_with('#') && h.starts_with(' ')).then(|| slug(h))
        })
        .collect()
}

/// The link targets of a page's prose: (line, target).
fn links(text: &str) -> Vec<(usize, String)> {
    let (_, prose) = split(text);
    let mut out = Vec::new();
    for (n, line) in prose {
        // Inline code is not a link.
        let outside: String = line
            .split('`')
            .enumerate()
            .filter(|(i, _)| i % 2 == 0)
            .map(|(_, s)| s)
            .collect::<Vec<_>>()
            .join(" ");
        let mut rest = outside.as_str();
        while let Some(i) = rest.find("](") {
            let tail = &rest[i + 2..];
            let Some(end) = tail.find(')') else { break };
            out.push((n, tail[..end].trim().to_string()));
            rest = &tail[end..];
        }
    }
    out
}

#[test]
fn every_link_in_the_docs_points_at_a_file_and_heading_that_exist() {
    let mut bad = Vec::new();
    let mut checked = 0;
    for page in pages() {
        let text = read(&page);
        for (n, target) in links(&text) {
            if target.starts_with("http://")
                || target.starts_with("https://")
                || target.starts_with("mailto:")
            {
                continue;
            }
            checked += 1;
            let (file, anchor) = match target.split_once('#') {
                Some((f, a)) => (f, Some(a)),
                None => (target.as_str(), None),
            };
            let path = if file.is_empty() {
                page.clone()
            } else {
                page.parent().unwrap_or(&root()).join(file)
            };
            if !path.exists() {
                bad.push(format!("{}:{n}: {target}: no such file", rel(&page)));
                continue;
            }
            if let Some(a) = anchor {
                if !anchors(&read(&path)).contains(a) {
                    bad.push(format!(
                        "{}:{n}: {target}: no heading #{a} there",
                        rel(&page)
                    ));
                }
            }
        }
    }
    assert!(
        checked > 40,
        "only {checked} links found: the parser lost them"
    );
    assert!(
        bad.is_empty(),
        "{} broken links:\n{}",
        bad.len(),
        bad.join("\n")
    );
}

#[test]
fn every_docs_page_is_reachable_from_the_readme() {
    // Follow relative .md links from README.md.
    let mut seen = BTreeSet::new();
    let mut todo = vec![root().join("README.md")];
    while let Some(p) = todo.pop() {
        let Ok(canon) = p.canonicalize() else {
            continue;
        };
        if !seen.insert(canon.clone()) {
            continue;
        }
        for (_, target) in links(&read(&canon)) {
            let file = target.split('#').next().unwrap_or("");
            if file.ends_with(".md") && !file.contains("://") {
                todo.push(canon.parent().unwrap_or(&root()).join(file));
            }
        }
    }
    let unreached: Vec<_> = pages()
        .into_iter()
        .filter(|p| !seen.contains(&p.canonicalize().unwrap_or_else(|_| p.clone())))
        .map(|p| rel(&p))
        .collect();
    assert!(
        unreached.is_empty(),
        "not reachable from README.md: {unreached:?}"
    );
}

#[test]
fn the_readme_stays_a_front_door() {
    let n = read(&root().join("README.md")).chars().count();
    assert!(n <= 15_000, "README.md has {n} characters (at most 15 000)");
}

// ------------------------------------------------------------------------------------------
// Config snippets

/// Merges `frag` into `base` as a reader would apply it: each section of the fragment takes the
/// place of the base's (a snippet shows a section whole: `[vehicle]` with `lights_frd_m` is
/// the vehicle "instead of" the one-light offset), but a `[[cameras]]` entry is merged key by
/// key into the base camera of its name (or added).
fn merge(base: &mut toml::Table, frag: toml::Table) {
    for (k, v) in frag {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Array(b)), toml::Value::Array(f)) if k == "cameras" => {
                for cam in f {
                    let name = cam.get("name").cloned();
                    let same = b
                        .iter_mut()
                        .find(|c| name.is_some() && c.get("name") == name.as_ref());
                    match (same, cam) {
                        (Some(toml::Value::Table(bc)), toml::Value::Table(fc)) => {
                            bc.extend(fc);
                        }
                        (_, cam) => b.push(cam),
                    }
                }
            }
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// Strings of a snippet that name a file it needs (relative paths with a file's extension).
fn named_files(v: &toml::Value, out: &mut Vec<String>) {
    match v {
        toml::Value::String(s) => {
            let ext = Path::new(s).extension().and_then(|e| e.to_str());
            if matches!(ext, Some("pem" | "key" | "crt")) && !s.starts_with('/') {
                out.push(s.clone());
            }
        }
        toml::Value::Array(a) => a.iter().for_each(|x| named_files(x, out)),
        toml::Value::Table(t) => t.values().for_each(|x| named_files(x, out)),
        _ => {}
    }
}

/// The config a snippet stands for, ready for `check`.
fn config_of(snippet: &str) -> Result<toml::Table, String> {
    let frag: toml::Table = snippet.parse().map_err(|e| format!("not TOML: {e}"))?;
    let is_pattern_file = snippet
        .lines()
        .next()
        .is_some_and(|l| l.trim() == "# pattern.toml");
    let whole = frag.contains_key("room") && frag.contains_key("cameras");
    if whole {
        return Ok(frag);
    }
    let mut base: toml::Table = read(&root().join("config/paper-lab.toml"))
        .parse()
        .map_err(|e| format!("config/paper-lab.toml: {e}"))?;
    // `[[vehicles]]` is instead of `[vehicle]` and `[link]`.
    if frag.contains_key("vehicles") {
        base.remove("vehicle");
        base.remove("link");
    }
    if is_pattern_file {
        let mut t = toml::Table::new();
        t.insert("pattern".into(), toml::Value::Table(frag));
        merge(&mut base, t);
    } else {
        merge(&mut base, frag);
    }
    Ok(base)
}

fn check_config(config: &toml::Table) -> Result<String, String> {
    let dir = tempfile::tempdir().map_err(|e| e.to_string())?;
    let mut files = Vec::new();
    named_files(&toml::Value::Table(config.clone()), &mut files);
    for f in files {
        let p = dir.path().join(f);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent).map_err(|e| e.to_string())?;
        }
        std::fs::write(&p, "").map_err(|e| e.to_string())?;
    }
    let path = dir.path().join("snippet.toml");
    std::fs::write(&path, toml::to_string(config).map_err(|e| e.to_string())?)
        .map_err(|e| e.to_string())?;
    let out = Command::new(env!("CARGO_BIN_EXE_fisheye-mocap"))
        .args(["check", "--config"])
        .arg(&path)
        .output()
        .map_err(|e| e.to_string())?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).trim().to_string())
    }
}

#[test]
fn every_config_snippet_in_the_docs_passes_check() {
    let mut bad = Vec::new();
    let mut checked = 0;
    for page in pages() {
        let (blocks, _) = split(&read(&page));
        for b in blocks.iter().filter(|b| b.lang == "toml") {
            checked += 1;
            if let Err(e) = config_of(&b.text).and_then(|c| check_config(&c)) {
                bad.push(format!("{}:{}: {e}", rel(&page), b.line));
            }
        }
    }
    assert!(checked >= 4, "only {checked} TOML snippets found");
    assert!(
        bad.is_empty(),
        "{} snippets fail check:\n{}",
        bad.len(),
        bad.join("\n")
    );
}

#[test]
fn the_snippet_check_refuses_a_bad_field() {
    let bad = config_of("[link]\nrate_hz = -3.0\n").and_then(|c| check_config(&c));
    assert!(bad.is_err(), "a negative rate passed check");
    let good = config_of("[ui]\nlisten = \"127.0.0.1:8080\"\n").and_then(|c| check_config(&c));
    assert!(good.is_ok(), "{good:?}");
}

// ------------------------------------------------------------------------------------------
// Troubleshooting

#[test]
fn every_no_fix_reason_of_the_status_line_is_in_troubleshooting() {
    let page = read(&root().join("docs/troubleshooting.md"));
    let camera = CameraStats {
        frames: 100,
        no_blob: 1,
        only_static_lights: 1,
        coasting: 1,
        pattern_pending: 1,
        no_ray: 1,
        ..CameraStats::default()
    };
    let camera_why = camera
        .why_no_ray(&CameraStats::default())
        .expect("no reason");
    let fusion = FusionStats {
        groups: 100,
        too_few_rays: 1,
        near_parallel: 1,
        rays_miss: 1,
        rays_rejected: 1,
        filter_rejected: 1,
        single_rays_refused: 1,
        out_of_order: 1,
        other_no_fix: 1,
        stale_groups: 1,
        ambiguous_poses: 1,
        no_pose: 1,
        ..FusionStats::default()
    };
    let fusion_why = fusion.why_no_estimate(&FusionStats::default());
    // "reason in 1 of 100 frames, ..." and "100 groups of rays: reason (1), ...".
    let mut reasons: Vec<String> = camera_why
        .split(", ")
        .map(|r| r.trim_end_matches(" in 1 of 100 frames").to_string())
        .collect();
    let fusion_list = fusion_why
        .split_once(": ")
        .map(|(_, r)| r)
        .unwrap_or(&fusion_why);
    reasons.extend(
        fusion_list
            .split(", ")
            .map(|r| r.trim_end_matches(" (1)").to_string()),
    );
    assert!(reasons.len() >= 16, "{reasons:?}");
    let missing: Vec<_> = reasons
        .iter()
        .filter(|r| !page.contains(&format!("`{r}`")))
        .collect();
    assert!(
        missing.is_empty(),
        "docs/troubleshooting.md does not explain {missing:?}"
    );
}
