//! The only `unsafe` of the runtime's wake-up path: 32-bit words in one shared file
//! mapping, and futex waits (always with a timeout) and wakes on them.
//!
//! What it offers is safe to use: [`Mapping`] owns the mapping and hands out the words
//! as `&AtomicU32` (they live as long as the mapping); [`wait`] and [`wake`] are the
//! futex system calls on such a word (rustix's safe wrappers; shared, not private,
//! futexes, so that processes mapping the same file wait on the same word). The one
//! `unsafe` block left is the `mmap` and its `munmap`, and the borrow of a word.
//!
//! Two users: the lockstep run's tick word and doorbells ([`crate::lockstep`]) and the
//! bench's floor (`group_proc/src/bench/floor.rs`).

use rustix::mm::{MapFlags, ProtFlags};
use rustix::thread::futex;
use std::fs::OpenOptions;
use std::path::Path;
use std::sync::atomic::AtomicU32;
use std::time::Duration;

/// How many words a mapping holds (one page).
pub const WORDS: usize = 1024;
const BYTES: usize = WORDS * std::mem::size_of::<AtomicU32>();

/// A file of [`WORDS`] 32-bit words mapped shared into this process.
pub struct Mapping {
    base: std::ptr::NonNull<AtomicU32>,
}

impl std::fmt::Debug for Mapping {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Mapping")
    }
}

// SAFETY (Send/Sync): the mapping is only ever read and written through `AtomicU32`,
// which is itself Send and Sync; the pointer is not tied to a thread.
unsafe impl Send for Mapping {}
unsafe impl Sync for Mapping {}

impl Mapping {
    /// Creates `path` (zero-filled, mode 0600; it must not exist) and maps it.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        use std::os::unix::fs::OpenOptionsExt;
        let f = OpenOptions::new()
            .read(true)
            .write(true)
            .create_new(true)
            .mode(0o600)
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
            rustix::mm::mmap(
                std::ptr::null_mut(),
                BYTES,
                ProtFlags::READ | ProtFlags::WRITE,
                MapFlags::SHARED,
                f,
                0,
            )
        }?;
        let base = std::ptr::NonNull::new(p.cast::<AtomicU32>())
            .ok_or_else(|| std::io::Error::other("mmap returned null"))?;
        Ok(Self { base })
    }

    /// Word `i` (< [`WORDS`]; a larger index is a bug of the caller's layout).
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
            let _ = rustix::mm::munmap(self.base.as_ptr().cast(), BYTES);
        }
    }
}

/// Sleeps while `word` holds `expected`, at most `timeout` (FUTEX_WAIT). Returns at
/// once if it does not; may also return early (a wake, a signal): the caller re-reads.
pub fn wait(word: &AtomicU32, expected: u32, timeout: Duration) {
    let ts = futex::Timespec {
        tv_sec: timeout.as_secs().min(i32::MAX as u64) as _,
        tv_nsec: timeout.subsec_nanos() as _,
    };
    // the outcome (woken, EAGAIN: the word had changed, ETIMEDOUT, EINTR) needs no
    // handling: the caller re-reads the word
    let _ = futex::wait(word, futex::Flags::empty(), expected, Some(&ts));
}

/// Wakes up to `count` processes sleeping in [`wait`] on `word` (FUTEX_WAKE).
pub fn wake(word: &AtomicU32, count: u32) {
    let _ = futex::wake(word, futex::Flags::empty(), count.min(i32::MAX as u32));
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::Ordering;

    fn scratch(name: &str) -> std::path::PathBuf {
        let path = std::env::temp_dir().join(format!("shm-words-{name}-{}", std::process::id()));
        let _ = std::fs::remove_file(&path);
        path
    }

    #[test]
    fn a_second_mapping_of_the_file_sees_the_first_ones_stores() {
        let path = scratch("stores");
        let a = Mapping::create(&path).unwrap();
        let b = Mapping::open(&path).unwrap();
        a.word(3).store(42, Ordering::Release);
        a.word(WORDS - 1).store(7, Ordering::Release);
        assert_eq!(b.word(3).load(Ordering::Acquire), 42);
        assert_eq!(b.word(WORDS - 1).load(Ordering::Acquire), 7);
        assert_eq!(b.word(2).load(Ordering::Acquire), 0);
        drop((a, b));
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn a_file_that_exists_is_not_created_again_and_a_short_one_is_not_opened() {
        let path = scratch("short");
        std::fs::write(&path, [0u8; 8]).unwrap();
        assert!(Mapping::create(&path).is_err());
        assert!(Mapping::open(&path).is_err());
        std::fs::remove_file(&path).unwrap();
        assert!(Mapping::open(&path).is_err());
    }

    #[test]
    fn a_wait_on_a_changed_word_returns_and_a_wake_ends_a_wait() {
        let path = scratch("wake");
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

    #[test]
    fn a_wait_nobody_ends_returns_after_its_timeout() {
        let path = scratch("timeout");
        let m = Mapping::create(&path).unwrap();
        let start = std::time::Instant::now();
        wait(m.word(5), 0, Duration::from_millis(20));
        assert!(start.elapsed() >= Duration::from_millis(20));
        std::fs::remove_file(&path).unwrap();
    }
}
