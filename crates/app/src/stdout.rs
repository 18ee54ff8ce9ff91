//! Results printed on stdout. A reader that goes away (`relight info m.relight | head -1`) ends
//! the output, not the command: a broken pipe is a normal end, never a panic or an error.

use std::io::Write;

/// Prints `text` and a newline on stdout; a closed pipe is not an error.
pub(crate) fn print(text: &str) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    match out
        .write_all(text.as_bytes())
        .and_then(|()| out.write_all(b"\n"))
        .and_then(|()| out.flush())
    {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(anyhow::Error::new(e).context("writing to stdout"))
        }
        _ => Ok(()),
    }
}
