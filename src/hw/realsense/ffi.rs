//! A librealsense pipeline in callback mode, on the C API (`realsense-sys`).
//!
//! Why not `realsense-rust`'s pipeline: it offers only `wait`/`poll`, which go through the
//! pipeline's syncer, and the syncer hands out one frameset per depth frame with the newest gyro
//! and accel sample attached: 200 Hz of gyro comes out at 30 Hz (measured on the test
//! recording: 27 framesets, 27 gyro samples in 0.7 s, against 82 through a callback).
//! librealsense's own advice for IMU streams is the callback. Here the callback only moves each
//! frame into a librealsense frame queue (thread-safe, bounded, drops the oldest when full), and
//! [`CallbackPipeline::poll`] takes them out on the caller's thread; the frames are then wrapped
//! in `realsense-rust`'s frame types, which own and release them.

use std::ffi::{CStr, CString};
use std::path::Path;
use std::ptr::{self, NonNull};

use realsense_rust::pipeline::PipelineProfile;
use realsense_sys as sys;

/// A librealsense error as text.
#[derive(Debug, Clone, PartialEq)]
pub struct RsError(pub String);

impl std::fmt::Display for RsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Turns an `rs2_error` out-parameter into a result (and frees it).
fn check(err: *mut sys::rs2_error, what: &str) -> Result<(), RsError> {
    if err.is_null() {
        return Ok(());
    }
    // SAFETY: a non-null error from librealsense is valid until freed; its message is a
    // NUL-terminated string owned by it.
    let msg = unsafe {
        let m = sys::rs2_get_error_message(err);
        let s = if m.is_null() {
            "unknown error".to_string()
        } else {
            CStr::from_ptr(m).to_string_lossy().into_owned()
        };
        sys::rs2_free_error(err);
        s
    };
    Err(RsError(format!("{what}: {msg}")))
}

/// A librealsense context.
pub struct RawContext(NonNull<sys::rs2_context>);

// SAFETY: librealsense contexts are thread-safe; we only hand the pointer to its own calls.
unsafe impl Send for RawContext {}

impl RawContext {
    pub fn new() -> Result<Self, RsError> {
        let mut err = ptr::null_mut();
        // SAFETY: plain constructor call; the result is checked.
        let ctx = unsafe { sys::rs2_create_context(sys::RS2_API_VERSION as i32, &mut err) };
        check(err, "creating a librealsense context")?;
        NonNull::new(ctx)
            .map(Self)
            .ok_or_else(|| RsError("librealsense returned no context".into()))
    }
}

impl RawContext {
    /// How many RealSense devices are connected now.
    pub fn device_count(&self) -> Result<usize, RsError> {
        let mut err = ptr::null_mut();
        // SAFETY: the context is alive; the list is deleted after its count is read.
        unsafe {
            let list = sys::rs2_query_devices(self.0.as_ptr(), &mut err);
            check(err, "listing devices")?;
            if list.is_null() {
                return Ok(0);
            }
            let n = sys::rs2_get_device_count(list, &mut err);
            sys::rs2_delete_device_list(list);
            check(err, "counting devices")?;
            Ok(n.max(0) as usize)
        }
    }
}

impl Drop for RawContext {
    fn drop(&mut self) {
        // SAFETY: created by rs2_create_context, deleted once.
        unsafe { sys::rs2_delete_context(self.0.as_ptr()) }
    }
}

/// The streams to ask for.
pub enum Request<'a> {
    /// A live device: `(stream, width, height, format, fps)`; `serial` if not empty.
    Device {
        serial: &'a str,
        streams: Vec<(sys::rs2_stream, i32, i32, sys::rs2_format, i32)>,
    },
    /// Playback of a recording, all its streams.
    File { path: &'a Path, repeat: bool },
}

/// A started pipeline whose frames wait in a queue.
pub struct CallbackPipeline {
    pipe: NonNull<sys::rs2_pipeline>,
    queue: NonNull<sys::rs2_frame_queue>,
    config: NonNull<sys::rs2_config>,
    stopped: bool,
}

// SAFETY: the pipeline, queue and config are only touched through librealsense calls, which are
// thread-safe for these objects; the callback touches only the queue.
unsafe impl Send for CallbackPipeline {}

/// Runs on librealsense's thread: moves the frame (ownership included) into the queue.
unsafe extern "C" fn enqueue(frame: *mut sys::rs2_frame, queue: *mut std::os::raw::c_void) {
    // SAFETY: `queue` is the frame queue given at start, alive until after the pipeline stops.
    unsafe { sys::rs2_enqueue_frame(frame, queue) }
}

/// Frames queued before the oldest are dropped: two seconds of a 200 Hz gyro plus depth.
const QUEUE_CAPACITY: i32 = 512;

impl CallbackPipeline {
    /// Creates, configures and starts a pipeline; returns it with its profile (streams, device).
    pub fn start(ctx: &RawContext, request: &Request<'_>) -> Result<(Self, PipelineProfile), RsError> {
        let mut err = ptr::null_mut();
        // SAFETY (whole block): every pointer passed is either checked non-null right after its
        // constructor or a CString kept alive across the call; ownership of each object is taken
        // by `Self` (or freed here on the error paths by `Self`'s drop).
        unsafe {
            let config = sys::rs2_create_config(&mut err);
            check(err, "creating a pipeline config")?;
            let config = NonNull::new(config).ok_or_else(|| RsError("no config".into()))?;
            let queue = sys::rs2_create_frame_queue(QUEUE_CAPACITY, &mut err);
            if let Err(e) = check(err, "creating a frame queue") {
                sys::rs2_delete_config(config.as_ptr());
                return Err(e);
            }
            let Some(queue) = NonNull::new(queue) else {
                sys::rs2_delete_config(config.as_ptr());
                return Err(RsError("no frame queue".into()));
            };
            let pipe = sys::rs2_create_pipeline(ctx.0.as_ptr(), &mut err);
            if let Err(e) = check(err, "creating a pipeline") {
                sys::rs2_delete_frame_queue(queue.as_ptr());
                sys::rs2_delete_config(config.as_ptr());
                return Err(e);
            }
            let Some(pipe) = NonNull::new(pipe) else {
                sys::rs2_delete_frame_queue(queue.as_ptr());
                sys::rs2_delete_config(config.as_ptr());
                return Err(RsError("no pipeline".into()));
            };
            // From here on, drop cleans up.
            let mut this = Self {
                pipe,
                queue,
                config,
                stopped: true,
            };
            match request {
                Request::Device { serial, streams } => {
                    if !serial.is_empty() {
                        let s = CString::new(*serial)
                            .map_err(|_| RsError(format!("serial {serial:?} contains a NUL byte")))?;
                        sys::rs2_config_enable_device(config.as_ptr(), s.as_ptr(), &mut err);
                        check(err, &format!("selecting camera {serial}"))?;
                    }
                    for &(stream, w, h, format, fps) in streams {
                        sys::rs2_config_enable_stream(config.as_ptr(), stream, -1, w, h, format, fps, &mut err);
                        check(err, "enabling a stream")?;
                    }
                }
                Request::File { path, repeat } => {
                    let p = CString::new(path.as_os_str().as_encoded_bytes())
                        .map_err(|_| RsError(format!("path {} contains a NUL byte", path.display())))?;
                    sys::rs2_config_enable_device_from_file_repeat_option(
                        config.as_ptr(),
                        p.as_ptr(),
                        *repeat as i32,
                        &mut err,
                    );
                    check(err, &format!("opening recording {}", path.display()))?;
                }
            }
            let profile = sys::rs2_pipeline_start_with_config_and_callback(
                pipe.as_ptr(),
                config.as_ptr(),
                Some(enqueue),
                queue.as_ptr() as *mut std::os::raw::c_void,
                &mut err,
            );
            check(err, "starting the pipeline")?;
            this.stopped = false;
            let profile = NonNull::new(profile).ok_or_else(|| RsError("the pipeline has no profile".into()))?;
            if let Request::File { .. } = request {
                // Real time is librealsense's default; it is set anyway because the robot must
                // never run on a recording faster than it was recorded.
                let dev = sys::rs2_pipeline_profile_get_device(profile.as_ptr(), &mut err);
                check(err, "reading the playback device")?;
                if !dev.is_null() {
                    sys::rs2_playback_device_set_real_time(dev, 1, &mut err);
                    sys::rs2_delete_device(dev);
                    check(err, "setting playback to real time")?;
                }
            }
            let profile =
                PipelineProfile::try_from(profile).map_err(|e| RsError(format!("reading the profile: {e}")))?;
            Ok((this, profile))
        }
    }

    /// The next queued frame, if any. The caller owns it (wrap it, or release it).
    pub fn poll(&mut self) -> Result<Option<NonNull<sys::rs2_frame>>, RsError> {
        let mut err = ptr::null_mut();
        let mut frame = ptr::null_mut();
        // SAFETY: the queue is alive; the out-pointer is valid.
        let got = unsafe { sys::rs2_poll_for_frame(self.queue.as_ptr(), &mut frame, &mut err) };
        check(err, "reading the frame queue")?;
        Ok(if got != 0 { NonNull::new(frame) } else { None })
    }
}

impl Drop for CallbackPipeline {
    fn drop(&mut self) {
        // SAFETY: stop first, so no callback runs while the queue is deleted; each object is
        // deleted exactly once.
        unsafe {
            if !self.stopped {
                let mut err = ptr::null_mut();
                sys::rs2_pipeline_stop(self.pipe.as_ptr(), &mut err);
                let _ = check(err, "stopping the pipeline");
            }
            sys::rs2_delete_pipeline(self.pipe.as_ptr());
            sys::rs2_delete_frame_queue(self.queue.as_ptr());
            sys::rs2_delete_config(self.config.as_ptr());
        }
    }
}

/// What a queued frame is.
pub enum FrameKind {
    /// A frameset (depth, with colour when enabled).
    Composite,
    /// A single frame of this stream.
    Single(sys::rs2_stream),
}

/// Classifies `frame` without taking it.
pub fn frame_kind(frame: NonNull<sys::rs2_frame>) -> Result<FrameKind, RsError> {
    let mut err = ptr::null_mut();
    // SAFETY: `frame` is a live frame owned by the caller; out-pointers are valid locals.
    unsafe {
        let composite = sys::rs2_is_frame_extendable_to(
            frame.as_ptr(),
            sys::rs2_extension_RS2_EXTENSION_COMPOSITE_FRAME,
            &mut err,
        );
        check(err, "inspecting a frame")?;
        if composite != 0 {
            return Ok(FrameKind::Composite);
        }
        let profile = sys::rs2_get_frame_stream_profile(frame.as_ptr(), &mut err);
        check(err, "reading a frame's profile")?;
        let (mut stream, mut format, mut index, mut uid, mut fps) = (0, 0, 0, 0, 0);
        sys::rs2_get_stream_profile_data(
            profile,
            &mut stream,
            &mut format,
            &mut index,
            &mut uid,
            &mut fps,
            &mut err,
        );
        check(err, "reading a frame's stream")?;
        Ok(FrameKind::Single(stream))
    }
}

/// Gives a frame back to librealsense.
pub fn release(frame: NonNull<sys::rs2_frame>) {
    // SAFETY: the caller owned `frame` and does not use it again.
    unsafe { sys::rs2_release_frame(frame.as_ptr()) }
}
