//! What the offline tools (`reproduce`, `tune`, `sweep`) share: the preset they start
//! from, and a progress bar (on a terminal) or progress lines (in a log).

use std::io::IsTerminal as _;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use config::Source;

/// The preset an offline tool starts from, and its `--set` overrides.
#[derive(Debug, Clone, clap::Args)]
pub struct Base {
    /// Preset file (TOML). Without it, the embedded preset named by --preset.
    #[arg(long, value_name = "PATH", conflicts_with = "preset")]
    pub config: Option<PathBuf>,
    /// Embedded preset.
    #[arg(long, default_value = "pendulum", value_parser = clap::builder::PossibleValuesParser::new(config::EMBEDDED.map(|(n, _)| n)))]
    pub preset: String,
    /// Override a preset key for every run (validated as the controller's --set).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

impl Base {
    pub fn source(&self) -> Result<Source, String> {
        config::select(self.config.as_deref(), &self.preset).map_err(|e| e.to_string())
    }
}

/// A `KEY=VALUE` override; a value that is not a TOML number or boolean is quoted, so
/// that `controller.law=tdcge` works as `controller.law="tdcge"` does.
pub fn assignment(key: &str, value: &str) -> String {
    let bare = value.parse::<f64>().is_ok()
        || value == "true"
        || value == "false"
        || value.starts_with('"');
    if bare {
        format!("{key}={value}")
    } else {
        config::string_override(key, value)
    }
}

/// Counts finished items: a bar on a terminal, else a line every `every`.
#[derive(Debug)]
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    what: String,
    total: u64,
    done: u64,
    every: Duration,
    last: Instant,
    began: Instant,
}

impl Progress {
    pub fn new(what: &str, total: u64) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = indicatif::ProgressBar::new(total);
            // Without a known total (a search that stops when it may): a counter.
            let template = if total == 0 {
                "{spinner} {msg}: {pos} runs, {elapsed}"
            } else {
                "{spinner} {msg} [{bar:40}] {pos}/{len} runs, ETA {eta}"
            };
            bar.set_style(
                indicatif::ProgressStyle::with_template(template)
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                    .progress_chars("=> "),
            );
            bar.set_message(what.to_owned());
            bar
        });
        Self {
            bar,
            what: what.to_owned(),
            total,
            done: 0,
            every: Duration::from_secs(10),
            last: Instant::now(),
            began: Instant::now(),
        }
    }

    pub fn tick(&mut self, n: u64) {
        self.done += n;
        match &self.bar {
            Some(bar) => bar.set_position(self.done),
            None if self.last.elapsed() >= self.every || self.done == self.total => {
                self.last = Instant::now();
                let of = if self.total == 0 {
                    String::new()
                } else {
                    format!("/{}", self.total)
                };
                eprintln!(
                    "{}: {}{of} runs, {:.0} s",
                    self.what,
                    self.done,
                    self.began.elapsed().as_secs_f64()
                );
            }
            None => {}
        }
    }

    pub fn finish(self) {
        if let Some(bar) = self.bar {
            bar.finish_and_clear();
        }
    }
}

/// Runs `work` on every item on `jobs` threads, in any order, and returns the results
/// in the items' order; `progress` counts them as they finish.
pub fn parallel<T: Sync, R: Send>(
    items: &[T],
    jobs: usize,
    progress: &mut Progress,
    work: impl Fn(&T) -> R + Sync,
) -> Vec<R> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let next = AtomicUsize::new(0);
    let (tx, rx) = std::sync::mpsc::channel();
    let mut out: Vec<Option<R>> = (0..items.len()).map(|_| None).collect();
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1).min(items.len().max(1)) {
            let tx = tx.clone();
            let (next, work) = (&next, &work);
            scope.spawn(move || {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= items.len() {
                        break;
                    }
                    if tx.send((i, work(&items[i]))).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for (i, r) in rx {
            out[i] = Some(r);
            progress.tick(1);
        }
    });
    out.into_iter()
        .map(|r| r.expect("every item ran"))
        .collect()
}

/// The number of worker threads: `--jobs`, or the cores this process may use.
pub fn jobs(requested: Option<usize>) -> usize {
    requested.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    })
}
