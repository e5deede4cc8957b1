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

static INTERRUPTED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Takes Ctrl-C and SIGTERM from here on (also where the shell that started the tool
/// ignored them): the first one sets a flag that [`interrupted`] reads; the tool stops
/// between runs, with its outputs whole.
pub fn watch_interrupt() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ =
            ctrlc::set_handler(|| INTERRUPTED.store(true, std::sync::atomic::Ordering::Relaxed));
    });
}

/// Whether Ctrl-C (or SIGTERM) has come since [`watch_interrupt`].
pub fn interrupted() -> bool {
    INTERRUPTED.load(std::sync::atomic::Ordering::Relaxed)
}

/// Ends the tool on an interrupt: says what was kept, exits 130 (as a shell reports a
/// command ended by SIGINT).
pub fn exit_interrupted(what: &str, kept: &str) -> ! {
    eprintln!("{what}: interrupted (Ctrl-C or SIGTERM): {kept}");
    std::process::exit(130)
}

/// Runs `work` on every item on `jobs` threads, in any order, and returns the results
/// in the items' order; `progress` counts them as they finish. On an interrupt, no
/// further item starts; `interrupted` gets what has finished, and the tool ends.
pub fn parallel<T: Sync, R: Send>(
    items: &[T],
    jobs: usize,
    progress: &mut Progress,
    work: impl Fn(&T) -> R + Sync,
) -> Vec<R> {
    parallel_or(items, jobs, progress, work, |_| {
        exit_interrupted("stopped", "nothing written")
    })
}

/// [`parallel`], with what to do with the results so far on an interrupt.
pub fn parallel_or<T: Sync, R: Send>(
    items: &[T],
    jobs: usize,
    progress: &mut Progress,
    work: impl Fn(&T) -> R + Sync,
    on_interrupt: impl FnOnce(Vec<Option<R>>) -> std::convert::Infallible,
) -> Vec<R> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    watch_interrupt();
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
                    if i >= items.len() || interrupted() {
                        break;
                    }
                    if tx.send((i, work(&items[i]))).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        let mut on_interrupt = Some(on_interrupt);
        loop {
            match rx.recv_timeout(Duration::from_millis(50)) {
                Ok((i, r)) => {
                    out[i] = Some(r);
                    progress.tick(1);
                }
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            }
            if interrupted()
                && let Some(f) = on_interrupt.take()
            {
                // The runs under way are not waited for: the tool ends here.
                match f(std::mem::take(&mut out)) {}
            }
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
