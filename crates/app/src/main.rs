//! `relight`: bake light transport from a glTF scene (or the built-in default), compress it with
//! the adaptive blockwise PCA of Mahajan et al. 2007, and relight it on the GPU.

mod analyze;
mod bake_cmd;
mod cli;
mod envmaps;
mod info_cmd;
mod npy;
mod pipeline;
mod render_cmd;
mod source;
mod view;

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = cli::Cli::parse();
    let result = match cli.command {
        cli::Command::Bake(args) => bake_cmd::run(&args),
        cli::Command::Info(args) => info_cmd::run(&args),
        cli::Command::Render(args) => render_cmd::run(&args),
        cli::Command::View(args) => view::run(&args),
        cli::Command::Analyze(args) => analyze::run(&args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
