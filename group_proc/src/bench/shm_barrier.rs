//! The only `unsafe` of the benchmark: a few 32-bit words in one shared file mapping,
//! and futex waits (always with a timeout) and wakes on them.
//!
//! What it offers is safe to use: [`Mapping`] owns the mapping and hands out the words
//! as `&AtomicU32` (they live as long as the mapping); [`wait`] and [`wake`] are the
//! futex system calls on such a word. Shared (not private) futexes, so that processes
//! mapping the same file wait on the same word.

use std::fs::OpenOptions;
use std::os::fd::AsRawFd;
use std::path::Path;
use std::sync::atomic::AtomicU32;
use std::time::Duration;

/// How many words a mapping holds.
pub const WORDS: usize = 16;
const BYTES: usize = WORDS * std::mem::size_of::<AtomicU32>();

/// A file of [`WORDS`] 32-bit words mapped shared into this process.
pub struct Mapping {
    base: std::ptr::NonNull<AtomicU32>,
}

// SAFETY (Send/Sync): the mapping is only ever read and written through `AtomicU32`,
// which is itself Send and Sync; the pointer is not tied to a thread.
unsafe impl Send for Mapping {}
unsafe impl Sync for Mapping {}

impl Mapping {
    /// Creates `path` (zero-filled; it must not exist) and maps it.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        let f = OpenOptions::new()
            .read(true)
            .write(true)
            .create_new(true)
            .open(path)?;
        f.set_len(BYTES as u64)?;
        Self::map(&f)
    }

    /// Maps the existing `path` (made by [`Mapping::create`]).
    pub fn open(path: &Path) -> std::io::Result<Self> {
        let f = OpenOptions::new().read(true).write(true).open(path)?;
        if f.metadata()?.len() < BYTES as u64 {
            return Err(std::io::Error::other(format!(
                "{} is shorter than {BYTES} bytes",
                path.display()
            )));
        }
        Self::map(&f)
    }

    fn map(f: &std::fs::File) -> std::io::Result<Self> {
        // SAFETY: a fresh shared mapping of BYTES bytes of an open file at an address the
        // kernel picks; no existing memory is touched. The file is at least BYTES long
        // (checked or set above), so every mapped byte is backed. The descriptor may be
        // closed afterwards; the mapping stays.
        let p = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                BYTES,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                f.as_raw_fd(),
                0,
            )
        };
        if p == libc::MAP_FAILED {
            return Err(std::io::Error::last_os_error());
        }
        let base = std::ptr::NonNull::new(p.cast::<AtomicU32>())
            .ok_or_else(|| std::io::Error::other("mmap returned null"))?;
        Ok(Self { base })
    }

    /// Word `i` (< [`WORDS`]).
    pub fn word(&self, i: usize) -> &AtomicU32 {
        assert!(i < WORDS, "word {i} of {WORDS}");
        // SAFETY: `base` is page-aligned (so 4-byte aligned) and points at BYTES mapped,
        // readable and writable bytes that live until `self` is dropped, which the
        // returned borrow cannot outlive. Other processes touch these bytes only through
        // atomics too, and AtomicU32 has the layout of u32.
        unsafe { &*self.base.as_ptr().add(i) }
    }
}

impl Drop for Mapping {
    fn drop(&mut self) {
        // SAFETY: unmaps exactly the region `map` mapped; no borrow of it outlives
        // `self` (`word` borrows `self`).
        unsafe {
            libc::munmap(self.base.as_ptr().cast(), BYTES);
        }
    }
}

/// Sleeps while `word` holds `expected`, at most `timeout` (FUTEX_WAIT). Returns at
/// once if it does not; may also return early (a wake, a signal): the caller re-reads.
pub fn wait(word: &AtomicU32, expected: u32, timeout: Duration) {
    let ts = libc::timespec {
        tv_sec: timeout.as_secs().min(i32::MAX as u64) as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: FUTEX_WAIT reads the 4-byte word at `word` (valid, aligned, alive for the
    // call) and `ts` (a valid timespec on the stack); it writes nothing. The result
    // (0, EAGAIN, ETIMEDOUT, EINTR) needs no handling: the caller re-reads the word.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAIT,
            expected,
            &ts as *const libc::timespec,
        );
    }
}

/// Wakes up to `count` processes sleeping in [`wait`] on `word` (FUTEX_WAKE).
pub fn wake(word: &AtomicU32, count: u32) {
    // SAFETY: FUTEX_WAKE only uses the word's address as a key; it reads and writes no
    // memory of ours.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            libc::FUTEX_WAKE,
            count.min(i32::MAX as u32) as libc::c_int,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::Ordering;

    #[test]
    fn a_second_mapping_of_the_file_sees_the_first_ones_stores() {
        let path = std::env::temp_dir().join(format!("shm-barrier-test-{}", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let a = Mapping::create(&path).unwrap();
        let b = Mapping::open(&path).unwrap();
        a.word(3).store(42, Ordering::Release);
        assert_eq!(b.word(3).load(Ordering::Acquire), 42);
        assert_eq!(b.word(2).load(Ordering::Acquire), 0);
        drop((a, b));
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn a_wait_on_a_changed_word_returns_and_a_wake_ends_a_wait() {
        let path = std::env::temp_dir().join(format!("shm-barrier-wake-{}", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let m = std::sync::Arc::new(Mapping::create(&path).unwrap());
        // the word is 0, not 1: returns at once, whatever the timeout
        wait(m.word(0), 1, Duration::from_secs(600));
        let m2 = m.clone();
        let t = std::thread::spawn(move || {
            while m2.word(0).load(Ordering::Acquire) == 0 {
                wait(m2.word(0), 0, Duration::from_secs(60));
            }
        });
        m.word(0).store(1, Ordering::Release);
        wake(m.word(0), u32::MAX);
        t.join().unwrap();
        std::fs::remove_file(&path).unwrap();
    }
}
