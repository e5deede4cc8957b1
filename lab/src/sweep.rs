//! `tdcctl sweep`: every point of a grid of preset keys run on the simulator, in
//! parallel over the cores, shardable over many machines (`--shard K/N`), and
//! `tdcctl sweep-merge` to put the shards back together.
//!
//! The CSV has one row per point and joint. Its first line records what was swept, so
//! that the merge can check that the shards belong to one sweep and that none is missing.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::sim;

use crate::offline::{self, Base, Progress};

/// One key and the values it takes.
#[derive(Debug, Clone)]
pub struct Axis {
    pub key: String,
    pub values: Vec<String>,
}

/// Parses `KEY=V1,V2,…`.
pub fn axis(arg: &str) -> Result<Axis, String> {
    let (key, values) = arg.split_once('=').ok_or_else(|| {
        format!(
            "--grid {arg}: expected KEY=V1,V2,… (e.g. controller.joint.0.k_ge_per_s=50,100,200)"
        )
    })?;
    let values: Vec<String> = values
        .split(',')
        .map(str::trim)
        .filter(|v| !v.is_empty())
        .map(str::to_owned)
        .collect();
    if key.is_empty() || values.is_empty() {
        return Err(format!(
            "--grid {arg}: a key and at least one value are needed"
        ));
    }
    Ok(Axis {
        key: key.to_owned(),
        values,
    })
}

/// `K/N`, 1 ≤ K ≤ N.
pub fn shard(arg: &str) -> Result<(usize, usize), String> {
    let bad = || format!("--shard {arg}: expected K/N with 1 <= K <= N (e.g. 3/8)");
    let (k, n) = arg.split_once('/').ok_or_else(bad)?;
    let (k, n): (usize, usize) = (k.parse().map_err(|_| bad())?, n.parse().map_err(|_| bad())?);
    if k == 0 || n == 0 || k > n {
        return Err(bad());
    }
    Ok((k, n))
}

/// Points of one sweep (all shards), at most: a grid is built in memory, and a sweep of
/// 100 000 points runs for days on one machine.
pub const MAX_POINTS: usize = 100_000;

/// The grid's point count, checked before it is built; a key given twice is refused.
fn check_grid(axes: &[Axis]) -> Result<usize, String> {
    for (i, a) in axes.iter().enumerate() {
        if axes[..i].iter().any(|b| b.key == a.key) {
            return Err(format!(
                "--grid {}: the key is given twice: give each key once (its values in one list)",
                a.key
            ));
        }
    }
    let sizes: Vec<String> = axes.iter().map(|a| a.values.len().to_string()).collect();
    axes.iter()
        .try_fold(1usize, |n, a| n.checked_mul(a.values.len()))
        .filter(|n| *n <= MAX_POINTS)
        .ok_or_else(|| {
            format!(
                "--grid: {} points: a sweep has at most {MAX_POINTS}",
                sizes.join(" x ")
            )
        })
}

/// The values of every point, first axis slowest.
fn points(axes: &[Axis]) -> Vec<Vec<String>> {
    let mut out = vec![Vec::new()];
    for a in axes {
        out = out
            .into_iter()
            .flat_map(|p| {
                a.values.iter().map(move |v| {
                    let mut q = p.clone();
                    q.push(v.clone());
                    q
                })
            })
            .collect();
    }
    out
}

#[derive(Debug)]
pub struct Args {
    pub base: Base,
    pub grid: Vec<Axis>,
    pub shard: (usize, usize),
    pub jobs: Option<usize>,
    pub out: PathBuf,
}

const COLUMNS: &str =
    "joint,max_abs_error,mean_abs_error,chattering_per_s,noise_increments,peak_command,ending";

/// The first line: what identifies the sweep (the preset's text with the base sets, as a
/// digest, and every key with its values), then the number of points. Shards of one
/// sweep have it alike but for the shard.
fn meta(label: &str, digest: &str, base: &[String], grid: &[Axis], total: usize) -> String {
    let keys: Vec<String> = grid
        .iter()
        .map(|a| format!("{}={}", a.key, a.values.join(",")))
        .collect();
    format!(
        "# tdcctl sweep: preset={label} digest={digest} base={} grid={} points={total}",
        base.join(" "),
        keys.join(";")
    )
}

pub fn run(args: &Args) -> Result<u8, String> {
    check_grid(&args.grid)?;
    let source = args.base.source()?;
    let all = points(&args.grid);
    let (k, n) = args.shard;
    // This shard's points: every N-th from K−1, so that shards are alike in cost.
    // Every point of the sweep, not only this shard's, is validated before anything
    // runs: a bad value is named at once, on every machine alike.
    let mut presets = Vec::new();
    for (i, point) in all.iter().enumerate() {
        let mut sets = args.base.set.clone();
        for (a, v) in args.grid.iter().zip(point) {
            sets.push(offline::assignment(&a.key, v));
        }
        let preset = sim::load(&source, &sets).map_err(|e| format!("point {i}: {e}"))?;
        if i % n == k - 1 {
            presets.push((i, preset));
        }
    }
    // The preset's text and the base sets (which alone need not validate: a point's
    // keys may complete them).
    let digest: String = {
        use sha2::Digest as _;
        let mut h = sha2::Sha256::new();
        h.update(source.text.as_bytes());
        for s in &args.base.set {
            h.update(b"\n");
            h.update(s.as_bytes());
        }
        h.finalize()[..8]
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    };
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| {
            format!(
                "--out {}: cannot create its folder: {e}",
                args.out.display()
            )
        })?;
    }
    let mut text = meta(
        &source.label,
        &digest,
        &args.base.set,
        &args.grid,
        all.len(),
    );
    let _ = write!(text, " shard={k}/{n}\npoint");
    for a in &args.grid {
        let _ = write!(text, ",{}", a.key);
    }
    let _ = writeln!(text, ",{COLUMNS}");
    let mut progress = Progress::new(&format!("sweep {k}/{n}"), presets.len() as u64);
    let runs = offline::parallel_or(
        &presets,
        offline::jobs(args.jobs),
        &mut progress,
        |(_, p)| sim::simulate(p),
        |so_far| {
            // The points finished so far, a valid CSV (sweep-merge names the rest).
            let done = so_far.iter().filter(|r| matches!(r, Some(Ok(_)))).count();
            let finished = presets
                .iter()
                .zip(so_far)
                .filter_map(|(p, r)| Some((p, r?.ok()?)));
            let kept = match rows(&mut text, finished, &all).and_then(|_| write(&args.out, &text)) {
                Ok(()) => format!(
                    "{done} of {} points written to {}",
                    presets.len(),
                    args.out.display()
                ),
                Err(e) => e,
            };
            offline::exit_interrupted(&format!("sweep {k}/{n}"), &kept)
        },
    );
    progress.finish();
    let runs: Vec<_> = runs
        .into_iter()
        .map(|r| r.map_err(|e| e.to_string()))
        .collect::<Result<_, _>>()?;
    let failed = rows(&mut text, presets.iter().zip(runs), &all)?;
    write(&args.out, &text)?;
    eprintln!(
        "sweep {k}/{n}: {} of {} points, {failed} ended early, in {}",
        presets.len(),
        all.len(),
        args.out.display()
    );
    Ok(0)
}

/// The rows of the finished points; how many ended early.
fn rows<'a>(
    text: &mut String,
    finished: impl Iterator<Item = (&'a (usize, config::Preset), sim::Run)>,
    all: &[Vec<String>],
) -> Result<usize, String> {
    let mut failed = 0;
    for ((i, preset), run) in finished {
        let ending = match &run.failure {
            None => "completed".to_owned(),
            Some(f) => {
                failed += 1;
                format!("\"{}\"", f.replace('"', "'"))
            }
        };
        for j in 0..preset.axes() {
            let f = run.figures(j);
            let _ = write!(text, "{i}");
            for v in &all[*i] {
                let _ = write!(text, ",{v}");
            }
            let _ = writeln!(
                text,
                ",{},{:e},{:e},{:e},{:e},{:e},{ending}",
                preset.drive.axis[j].name(),
                f.max_abs_error,
                f.mean_abs_error,
                f.chattering_per_s,
                f.noise_increments,
                f.peak_command
            );
        }
    }
    Ok(failed)
}

/// Writes through a temporary file and a rename: a reader never sees half a file.
pub fn write(path: &Path, text: &str) -> Result<(), String> {
    let tmp = path.with_extension("csv.part");
    std::fs::write(&tmp, text)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            format!("--out {}: cannot write: {e}", path.display())
        })
}

/// Merges shards of one sweep into `out`, rows by point; refuses shards of different
/// sweeps, a point twice, or a missing one.
pub fn merge(inputs: &[PathBuf], out: &Path) -> Result<u8, String> {
    let mut sweep: Option<(String, String, usize)> = None;
    let mut rows: BTreeMap<usize, Vec<String>> = BTreeMap::new();
    for path in inputs {
        let name = path.display();
        let text =
            config::input::read_text(path, config::input::MAX_BYTES).map_err(|e| e.to_string())?;
        let mut lines = text.lines();
        let first = lines.next().unwrap_or_default();
        let (what, shard) = first
            .rsplit_once(" shard=")
            .filter(|(w, _)| w.starts_with("# tdcctl sweep: "))
            .ok_or_else(|| {
                format!("{name}:1: not a tdcctl sweep file (its first line is {first:?})")
            })?;
        let total: usize = what
            .rsplit_once(" points=")
            .and_then(|(_, p)| p.parse().ok())
            .ok_or_else(|| format!("{name}:1: no points= in {first:?}"))?;
        let header = lines.next().unwrap_or_default().to_owned();
        match &sweep {
            None => sweep = Some((what.to_owned(), header.clone(), total)),
            Some((w, h, _)) if w != what || *h != header => {
                return Err(format!(
                    "{name}: shard {shard} is of another sweep:\n  {what}\n  {header}\nagainst\n  {w}\n  {h}"
                ));
            }
            Some(_) => {}
        }
        let mut here: BTreeMap<usize, Vec<String>> = BTreeMap::new();
        for (n, line) in lines.enumerate() {
            let point: usize = line
                .split(',')
                .next()
                .and_then(|p| p.parse().ok())
                .filter(|p| *p < total)
                .ok_or_else(|| {
                    format!("{name}:{}: no point number below {total}: {line:?}", n + 3)
                })?;
            here.entry(point).or_default().push(line.to_owned());
        }
        for (point, lines) in here {
            if rows.insert(point, lines).is_some() {
                return Err(format!("{name}: point {point} is in another shard too"));
            }
        }
    }
    let (what, header, total) = sweep.ok_or("sweep-merge: no input files")?;
    let missing: Vec<usize> = (0..total).filter(|p| !rows.contains_key(p)).collect();
    if !missing.is_empty() {
        let shown: Vec<String> = missing.iter().take(10).map(usize::to_string).collect();
        return Err(format!(
            "sweep-merge: {} of {total} points missing (a shard not run or not given?): {}{}",
            missing.len(),
            shown.join(", "),
            if missing.len() > 10 { ", …" } else { "" }
        ));
    }
    let mut text = format!("{what} shard=1/1\n{header}\n");
    for lines in rows.values() {
        for l in lines {
            text.push_str(l);
            text.push('\n');
        }
    }
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("--out {}: cannot create its folder: {e}", out.display()))?;
    }
    write(out, &text)?;
    eprintln!(
        "sweep-merge: {total} points from {} files in {}",
        inputs.len(),
        out.display()
    );
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_grid_is_its_cartesian_product_first_axis_slowest() {
        let a = axis("x=1,2").unwrap();
        let b = axis("y=a,b,c").unwrap();
        let p = points(&[a, b]);
        assert_eq!(p.len(), 6);
        assert_eq!(p[0], ["1", "a"]);
        assert_eq!(p[2], ["1", "c"]);
        assert_eq!(p[3], ["2", "a"]);
    }

    #[test]
    fn bad_grids_and_shards_are_refused_by_name() {
        assert!(axis("x").unwrap_err().contains("expected KEY=V1,V2"));
        assert!(axis("x=").unwrap_err().contains("at least one value"));
        for s in ["0/3", "4/3", "1/0", "a/b", "3"] {
            assert!(shard(s).unwrap_err().contains("1 <= K <= N"), "{s}");
        }
        assert_eq!(shard("2/5").unwrap(), (2, 5));
    }

    #[test]
    fn a_grid_too_large_or_with_a_key_twice_is_refused_before_it_is_built() {
        let values = (0..1000)
            .map(|v| v.to_string())
            .collect::<Vec<_>>()
            .join(",");
        let big: Vec<Axis> = ["a", "b", "c"]
            .iter()
            .map(|k| axis(&format!("{k}={values}")).unwrap())
            .collect();
        let e = check_grid(&big).unwrap_err();
        assert_eq!(
            e,
            "--grid: 1000 x 1000 x 1000 points: a sweep has at most 100000"
        );
        assert_eq!(check_grid(&big[..1]), Ok(1000));
        let twice = [
            axis("x=1,2").unwrap(),
            axis("y=1").unwrap(),
            axis("x=3").unwrap(),
        ];
        assert!(
            check_grid(&twice)
                .unwrap_err()
                .starts_with("--grid x: the key is given twice")
        );
    }

    #[test]
    fn words_are_quoted_and_numbers_are_not() {
        assert_eq!(offline::assignment("a.b", "tdcge"), "a.b=\"tdcge\"");
        assert_eq!(offline::assignment("a.b", "1e-3"), "a.b=1e-3");
        assert_eq!(offline::assignment("a.b", "true"), "a.b=true");
    }

    fn args(dir: &Path, shard: (usize, usize), name: &str) -> Args {
        Args {
            base: Base {
                config: None,
                preset: "pendulum".into(),
                set: vec!["controller.duration_s=2.0".into()],
            },
            grid: vec![
                axis("controller.law=tdc,tdcge").unwrap(),
                axis("controller.joint.0.k_ge_per_s=50,100").unwrap(),
            ],
            shard,
            jobs: Some(2),
            out: dir.join(name),
        }
    }

    #[test]
    fn shards_merged_are_the_whole_sweep_and_a_missing_or_doubled_shard_is_refused() {
        let dir = std::env::temp_dir().join(format!("tdc-sweep-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        run(&args(&dir, (1, 1), "all.csv")).unwrap();
        run(&args(&dir, (1, 3), "a.csv")).unwrap();
        run(&args(&dir, (2, 3), "b.csv")).unwrap();
        run(&args(&dir, (3, 3), "c.csv")).unwrap();
        let shards: Vec<PathBuf> = ["a.csv", "b.csv", "c.csv"]
            .iter()
            .map(|n| dir.join(n))
            .collect();
        merge(&shards, &dir.join("m.csv")).unwrap();
        let body = |n: &str| {
            let t = std::fs::read_to_string(dir.join(n)).unwrap();
            t.lines().skip(1).map(str::to_owned).collect::<Vec<_>>()
        };
        let all = body("all.csv");
        // 4 points of one joint each, and the laws differ.
        assert_eq!(all.len(), 5);
        assert_eq!(body("m.csv"), all);
        assert_ne!(all[1].split(',').nth(4), all[3].split(',').nth(4));
        let missing = merge(&shards[..2], &dir.join("m2.csv")).unwrap_err();
        assert!(missing.contains("1 of 4 points missing"), "{missing}");
        let doubled =
            merge(&[shards[0].clone(), shards[0].clone()], &dir.join("m3.csv")).unwrap_err();
        assert!(doubled.contains("in another shard too"), "{doubled}");
        let mut other = args(&dir, (1, 1), "other.csv");
        other.base.set.push("controller.joint.0.mbar=0.5".into());
        run(&other).unwrap();
        // Same keys, other values: another sweep too.
        let mut values = args(&dir, (2, 3), "values.csv");
        values.grid[1] = axis("controller.joint.0.k_ge_per_s=60,100").unwrap();
        run(&values).unwrap();
        let mixed = [shards[0].clone(), dir.join("values.csv"), shards[2].clone()];
        let err = merge(&mixed, &dir.join("m5.csv")).unwrap_err();
        assert!(err.contains("of another sweep"), "{err}");
        let foreign = merge(
            &[shards[0].clone(), dir.join("other.csv")],
            &dir.join("m4.csv"),
        )
        .unwrap_err();
        assert!(foreign.contains("of another sweep"), "{foreign}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
