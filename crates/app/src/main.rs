//! `relight`: bake light transport from a glTF scene (or the built-in default), compress it with
//! the adaptive blockwise PCA of Mahajan et al. 2007, and relight it on the GPU.

mod analyze;
mod bake_cmd;
mod cli;
mod envmaps;
mod info_cmd;
mod lock;
mod memory_guard;
mod npy;
mod output_check;
mod pipeline;
mod render_cmd;
mod source;
mod stdout;
mod view;

use clap::Parser;

#[global_allocator]
static ALLOCATOR: memory_guard::Guard = memory_guard::Guard;

/// An error and its causes, each said once: a cause whose text its context already quotes
/// (an OS error that a library error repeats, for instance) is left out.
fn report(e: &anyhow::Error) -> String {
    let mut msg = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if text.is_empty() || msg.contains(&text) {
            continue;
        }
        if !msg.is_empty() {
            msg.push_str(": ");
        }
        msg.push_str(&text);
    }
    msg
}

/// `relight analyze`, whose output folder is removed again if the analysis failed before
/// writing anything into it (a full disk refused its first file).
fn analyze(args: &analyze::AnalyzeArgs) -> anyhow::Result<()> {
    let fresh = !args.output.exists();
    let result = analyze::run(args);
    if result.is_err() && fresh {
        // `remove_dir` removes only an empty folder: whole files already written stay.
        let _ = std::fs::remove_dir(&args.output);
    }
    result
}

fn main() -> std::process::ExitCode {
    let cli = cli::Cli::parse();
    let result = match cli.command {
        cli::Command::Bake(args) => bake_cmd::run(&args),
        cli::Command::Info(args) => info_cmd::run(&args),
        cli::Command::Render(args) => render_cmd::run(&args),
        cli::Command::View(args) => view::run(&args),
        cli::Command::Analyze(args) => analyze(&args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", report(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_os_error_is_said_once() {
        let io = std::io::Error::from_raw_os_error(21);
        let lib = compress::ModelError::Io(io);
        let e = anyhow::Error::new(lib).context("reading m.relight");
        let text = report(&e);
        assert_eq!(text.matches("os error 21").count(), 1, "{text}");
        assert!(text.starts_with("reading m.relight: "), "{text}");
        let chained = anyhow::anyhow!("inner").context("outer");
        assert_eq!(report(&chained), "outer: inner");
    }
}
