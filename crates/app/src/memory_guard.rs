//! Holding a bake to its memory limit. A bake is admitted when the least it can need fits (its
//! global basis count N is known only once the basis is fitted); when the most it may need
//! does not, [`hold_to`] caps the process's data segment (`RLIMIT_DATA`) at the limit, so the
//! bake can never take more. The first allocation refused by that cap ends the process (exit
//! status 1) with the message [`hold_to`] was given (finished work stays in the checkpoint)
//! instead of letting the machine swap or the kernel kill something else.

use std::alloc::{GlobalAlloc, Layout, System};
use std::io::Write;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

/// The system allocator, reporting the first allocation it refuses once a limit is set.
pub(crate) struct Guard;

/// What to print when the limit is reached (set by [`hold_to`]).
static MESSAGE: OnceLock<String> = OnceLock::new();
/// A file to remove when the limit is reached (the bake's lock), as a C string made in advance.
#[cfg(target_os = "linux")]
static REMOVE: OnceLock<std::ffi::CString> = OnceLock::new();
static REPORTED: AtomicBool = AtomicBool::new(false);

fn refused(layout: Layout) {
    let Some(msg) = MESSAGE.get() else {
        return;
    };
    if REPORTED.swap(true, Ordering::Relaxed) {
        // Another thread is reporting and ending the process: wait for it.
        loop {
            std::thread::sleep(std::time::Duration::from_secs(1));
        }
    }
    // No allocation here: the message was formatted in advance, the size goes through a
    // buffer on the stack.
    let mut buf = [0u8; 96];
    let mut cur = std::io::Cursor::new(&mut buf[..]);
    let _ = writeln!(
        cur,
        " (an allocation of {} bytes was refused)",
        layout.size()
    );
    let n = cur.position() as usize;
    let mut err = std::io::stderr().lock();
    let _ = err.write_all(msg.as_bytes());
    let _ = err.write_all(&buf[..n]);
    drop(err);
    // Ended here, before the caller sees the failure: a library that unwraps a failed
    // reservation would panic, and a panic's backtrace allocates (and waits forever on the lock
    // the allocation error hook takes). Finished checkpoint files are whole; a temporary file
    // being written is removed by the next write into its folder.
    #[cfg(target_os = "linux")]
    {
        if let Some(path) = REMOVE.get() {
            // SAFETY: `path` is a NUL-terminated string that lives as long as the process.
            unsafe { libc::unlink(path.as_ptr()) };
        }
        // SAFETY: `_exit` ends the process at once; nothing runs after it.
        unsafe { libc::_exit(1) }
    }
    #[cfg(not(target_os = "linux"))]
    std::process::abort()
}

// SAFETY: every call is forwarded to `System` with the same arguments; the only addition is a
// report, which neither allocates nor touches the memory handed out.
unsafe impl GlobalAlloc for Guard {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller upholds `GlobalAlloc::alloc`'s contract, passed on unchanged.
        let p = unsafe { System.alloc(layout) };
        if p.is_null() {
            refused(layout);
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: as `alloc`.
        let p = unsafe { System.alloc_zeroed(layout) };
        if p.is_null() {
            refused(layout);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from this allocator, that is from `System`, with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: `ptr` came from `System` with `layout`; the caller upholds the rest.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if p.is_null() {
            // SAFETY: `new_size` is non-zero and a valid size for `layout`'s alignment, as
            // `realloc`'s contract requires of the caller.
            refused(unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) });
        }
        p
    }
}

/// The process's data segment now (`VmData` of `/proc/self/status`), in bytes.
#[cfg(target_os = "linux")]
fn data_segment() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmData:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Caps the data this process may allocate from now on at `bytes` more than it holds, and
/// sets the message printed (with a newline added) and the file removed (`remove`, the bake's
/// lock) when an allocation is refused. Returns whether the cap is in place (only on Linux).
pub(crate) fn hold_to(bytes: u64, message: String, remove: &std::path::Path) -> bool {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::ffi::OsStrExt;
        if let Ok(c) = std::ffi::CString::new(remove.as_os_str().as_bytes()) {
            let _ = REMOVE.set(c);
        }
        let Some(now) = data_segment() else {
            return false;
        };
        let mut limit = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: `getrlimit` writes the current limits into the struct it is given.
        if unsafe { libc::getrlimit(libc::RLIMIT_DATA, &mut limit) } != 0 {
            return false;
        }
        let cap = now.saturating_add(bytes) as libc::rlim_t;
        limit.rlim_cur = limit.rlim_cur.min(cap).min(limit.rlim_max);
        let _ = MESSAGE.set(message);
        // SAFETY: `setrlimit` reads the struct it is given and lowers only this process's
        // soft limit (the hard limit is kept).
        unsafe { libc::setrlimit(libc::RLIMIT_DATA, &limit) == 0 }
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = (bytes, message, remove);
        false
    }
}
