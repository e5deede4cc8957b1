//! Every command the README and the guides tell a user to type parses.
//!
//! Each `sh` block of `README.md` and `docs/**/*.md` is read, its lines split into
//! commands (on `&&`, `||`, `;`, `|` and `&`), and every command that runs one of the
//! project's binaries (`target/release/<bin>`, `cargo run … -p <package> [--bin <bin>]
//! -- …`, or the binary by name as a deployment's `PATH` has it) is run with the
//! environment variable `TDC_CHECK_ARGS` set: the binary parses its command line as it
//! would and exits 0 without running (`config::cli::parse`), or exits 64 with clap's
//! message. `.ci/run` runs the README's two commands themselves, verbatim.

use std::path::{Path, PathBuf};

use tdc_tests::bins;

/// The project's binaries, and the package whose `default-run` each is.
const BINARIES: [(&str, &str); 4] = [
    ("controller", "controller"),
    ("tdcctl", "tdcctl"),
    ("plant-sim", "plant-sim"),
    ("ecat-drive", "ecat-drive"),
];

/// A guide larger than this is not a guide; the test refuses to read it whole.
const MAX_DOC_BYTES: u64 = 1 << 20;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn markdown_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("directory entry").path())
        .collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            markdown_files(&path, out);
        } else if path.extension().is_some_and(|x| x == "md") {
            out.push(path);
        }
    }
}

fn read_bounded(path: &Path) -> String {
    let len = std::fs::metadata(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .len();
    assert!(len <= MAX_DOC_BYTES, "{}: {len} bytes", path.display());
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The lines of every ```` ```sh ```` block, continuation lines (`\` at the end) joined,
/// with the line number each starts on.
fn sh_lines(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut in_block = false;
    let mut pending: Option<(usize, String)> = None;
    for (i, line) in text.lines().enumerate() {
        let trimmed = line.trim();
        if !in_block {
            in_block = trimmed == "```sh";
            continue;
        }
        if trimmed == "```" {
            in_block = false;
            continue;
        }
        let (start, mut joined) = pending.take().unwrap_or((i + 1, String::new()));
        match trimmed.strip_suffix('\\') {
            Some(head) => {
                joined.push_str(head);
                joined.push(' ');
                pending = Some((start, joined));
            }
            None => {
                joined.push_str(trimmed);
                out.push((start, joined));
            }
        }
    }
    out
}

/// The commands of one shell line, as argument vectors, without redirections and
/// leading `VAR=value` assignments.
fn commands(line: &str) -> Vec<Vec<String>> {
    let Some(words) = shlex::split(line) else {
        panic!("not a shell line: {line}");
    };
    let mut out = Vec::new();
    let mut current: Vec<String> = Vec::new();
    let mut words = words.into_iter();
    while let Some(word) = words.next() {
        if ["&&", "||", ";", "|", "&"].contains(&word.as_str()) {
            out.push(std::mem::take(&mut current));
            continue;
        }
        let (body, ends) = match word.strip_suffix(';').or_else(|| word.strip_suffix('&')) {
            Some(body) if !body.is_empty() && !body.ends_with('>') => (body.to_owned(), true),
            _ => (word, false),
        };
        if body.starts_with('>') || body.starts_with("2>") || body.starts_with('<') {
            // `> FILE` takes the next word; `2>&1`, `>/dev/null` carry their target.
            if !ends && (body == ">" || body == "2>" || body == "<" || body == ">>") {
                words.next();
            }
            if ends {
                out.push(std::mem::take(&mut current));
            }
            continue;
        }
        let assignment = current.is_empty()
            && body.split_once('=').is_some_and(|(name, _)| {
                !name.is_empty() && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
            });
        let keyword = current.is_empty()
            && ["until", "while", "do", "then", "exec", "sudo"].contains(&body.as_str());
        if !assignment && !keyword {
            current.push(body);
        }
        if ends {
            out.push(std::mem::take(&mut current));
        }
    }
    out.push(current);
    out.retain(|c| !c.is_empty());
    out
}

/// The binary and its arguments, where `command` runs one of the project's.
fn project_invocation(command: &[String]) -> Option<(&'static str, Vec<String>)> {
    let program = command[0].as_str();
    if program == "cargo" && command.get(1).is_some_and(|w| w == "run") {
        let split = command
            .iter()
            .position(|w| w == "--")
            .unwrap_or(command.len());
        let flag = |name: &str| {
            command[..split]
                .iter()
                .position(|w| w == name)
                .and_then(|i| command.get(i + 1))
        };
        if command[..split].iter().any(|w| w == "--example") {
            return None;
        }
        let package = flag("-p").or_else(|| flag("--package"))?;
        let bin = flag("--bin").map(String::as_str).unwrap_or_else(|| {
            BINARIES
                .iter()
                .find(|(_, p)| p == package)
                .map(|(b, _)| *b)
                .unwrap_or_else(|| panic!("`cargo run -p {package}` runs no binary of ours"))
        });
        let bin = BINARIES.iter().find(|(b, _)| *b == bin)?.0;
        return Some((bin, command.get(split + 1..).unwrap_or_default().to_vec()));
    }
    let name = program.rsplit('/').next()?;
    let bin = BINARIES.iter().find(|(b, _)| *b == name)?.0;
    let ours =
        program == name || program.starts_with("target/") || program.starts_with("./target/");
    ours.then(|| (bin, command[1..].to_vec()))
}

#[test]
fn every_command_the_docs_give_parses() {
    let root = workspace();
    let mut files = vec![root.join("README.md")];
    markdown_files(&root.join("docs"), &mut files);
    let mut checked = 0;
    let mut failures = Vec::new();
    for file in &files {
        let text = read_bounded(file);
        for (line_no, line) in sh_lines(&text) {
            for command in commands(&line) {
                // A synopsis (`tdcctl foxglove [--port N]`, `--preset NAME…`) shows the
                // form of a command, not one to type as it stands.
                if command
                    .iter()
                    .any(|w| w.starts_with('[') || w.contains('…'))
                {
                    continue;
                }
                let Some((bin, args)) = project_invocation(&command) else {
                    continue;
                };
                let output = std::process::Command::new(bins::bin(bin))
                    .args(&args)
                    .env("TDC_CHECK_ARGS", "1")
                    .env("NO_COLOR", "1")
                    .output()
                    .expect("run the binary");
                checked += 1;
                if !output.status.success() {
                    failures.push(format!(
                        "{}:{line_no}: `{bin} {}` does not parse ({}): {}",
                        file.strip_prefix(&root).unwrap_or(file).display(),
                        args.join(" "),
                        output.status,
                        String::from_utf8_lossy(&output.stderr).trim()
                    ));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    // The README alone gives a controller and a tdcctl command: a reader that found
    // none has stopped reading the blocks.
    assert!(checked >= 2, "only {checked} commands found in the docs");
    eprintln!("{checked} commands of the docs parse");
}

#[test]
fn the_splitter_finds_commands_where_a_shell_would() {
    let cmds = commands("until target/release/tdcctl status > /dev/null 2>&1; do sleep 0.2; done");
    assert_eq!(
        cmds,
        vec![
            vec!["target/release/tdcctl".to_owned(), "status".to_owned()],
            vec!["sleep".to_owned(), "0.2".to_owned()],
            vec!["done".to_owned()],
        ]
    );
    let cmds = commands("CTL_CPU=1 DRIVE_CPU=0 scripts/bench.sh 20 & # comment");
    assert_eq!(
        cmds,
        vec![vec!["scripts/bench.sh".to_owned(), "20".to_owned()]]
    );
    let (bin, args) = project_invocation(
        &commands("cargo run --release -p tdcctl -- reproduce --out out/reproduce")[0],
    )
    .expect("a project binary");
    assert_eq!(
        (bin, args),
        (
            "tdcctl",
            vec![
                "reproduce".to_owned(),
                "--out".to_owned(),
                "out/reproduce".to_owned()
            ]
        )
    );
    assert_eq!(
        project_invocation(&commands("cargo run --release -p controller")[0]).map(|(b, _)| b),
        Some("controller")
    );
    assert!(project_invocation(&commands("python3 -m venv v")[0]).is_none());
}
