//! Running the real console in a pseudo-terminal, driven by a Python script (the standard
//! library's `pty`): the interpreter check and the script's common part.

use std::process::Command;

/// `$DPOOM_PYTHON` (default `python3`) when it has the `pty` module; `None` (the caller skips
/// with a printed reason) otherwise.
pub fn python_with_pty() -> Option<String> {
    let py = std::env::var("DPOOM_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = Command::new(&py)
        .args(["-c", "import pty"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !ok {
        eprintln!("skipping: no {py} with the pty module");
        return None;
    }
    Some(py)
}

/// The script's head: `sys.argv[1]` is the binary, `sys.argv[2]` the log folder and the rest
/// the console's arguments after `run`. It forks the console on a 120 x 40 terminal and defines
/// `pump(seconds)`, which reads (and discards) the screen while time passes, and `key(bytes)`.
pub const PRELUDE: &str = r#"
import os, pty, sys, time, select, fcntl, termios, struct
exe, logs, rest = sys.argv[1], sys.argv[2], sys.argv[3:]
pid, fd = pty.fork()
if pid == 0:
    os.environ["TERM"] = "xterm-256color"
    os.execv(exe, [exe, "run", "--record", "--log-dir", logs] + rest)
fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
def pump(t):
    end = time.time() + t
    while time.time() < end:
        r, _, _ = select.select([fd], [], [], 0.05)
        if r:
            try:
                os.read(fd, 65536)
            except OSError:
                return
def key(k):
    os.write(fd, k); pump(0.1)
def finish():
    _, status = os.waitpid(pid, 0)
    sys.exit(os.waitstatus_to_exitcode(status))
"#;
