//! The fixed-rate loop (docs/model.md §10): a thread that steps a model at
//! a haptic rate with the implicit solver, reads the device input and
//! publishes positions, feedback force and timing through lock-free triple
//! buffers, so neither side ever waits for the other.

use crate::error::{Error, Result};
use crate::geometry::Vec3;
use crate::interaction::{runtime_weights, Probe};
use crate::model::Model;
use crate::solver::{step_implicit, ImplicitSettings};
use crate::state::State;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use triple_buffer::{triple_buffer, Input, Output};

/// How the bulk weights follow the interaction (§7).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightsMode {
    Uniform,
    Runtime,
}

/// What the device side sends to the loop.
#[derive(Clone, Debug)]
pub struct DeviceInput {
    /// Device (tool tip) position, m; None when the probe is lifted.
    pub device: Option<Vec3>,
    pub weights: WeightsMode,
    /// Radius of influence `r` of §7, m.
    pub radius: f64,
    /// Locality β of the runtime weights (§7.3), in [0, 1].
    pub locality: f64,
    /// Incremented to ask the loop to reset to rest.
    pub reset_generation: u64,
}

/// Timing of the loop over its recent window.
#[derive(Clone, Copy, Debug, Default)]
pub struct LoopStats {
    pub steps: u64,
    /// Achieved step rate over the window, Hz.
    pub rate_hz: f64,
    pub step_median_us: f64,
    pub step_p99_us: f64,
    pub step_max_us: f64,
    /// Ticks whose step did not finish within the period, since start.
    pub overruns: u64,
}

/// What the loop publishes after every step.
#[derive(Clone, Debug)]
pub struct Frame {
    pub step: u64,
    /// Simulated time, s.
    pub time: f64,
    /// Positions, m, single precision for transport, shape (n,).
    pub positions: Vec<[f32; 3]>,
    /// Force on the device, N.
    pub feedback_force: Vec3,
    /// Contact point on the surface, m, if touching.
    pub contact: Option<Vec3>,
    /// (V - V0)/V0.
    pub volume_deviation: f64,
    pub stats: LoopStats,
    /// Set if the loop stopped on a solver error.
    pub error: Option<String>,
}

/// Settings of the loop.
#[derive(Clone, Copy, Debug)]
pub struct RealtimeConfig {
    pub rate_hz: f64,
    pub probe: Probe,
    pub weights: WeightsMode,
    pub radius: f64,
    pub settings: ImplicitSettings,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        RealtimeConfig {
            rate_hz: 1000.0,
            probe: Probe::default(),
            weights: WeightsMode::Runtime,
            radius: 0.02,
            settings: ImplicitSettings::realtime(),
        }
    }
}

/// A running loop. Dropping it stops the thread.
pub struct Realtime {
    input: Input<DeviceInput>,
    output: Output<Frame>,
    running: Arc<AtomicBool>,
    thread: Option<JoinHandle<State>>,
    pub model: Arc<Model>,
    pub config: RealtimeConfig,
}

impl Realtime {
    /// Starts stepping `model` from `state` (or rest) at `config.rate_hz`.
    pub fn start(model: Arc<Model>, state: Option<State>, config: RealtimeConfig) -> Result<Self> {
        if !(config.rate_hz.is_finite() && config.rate_hz > 0.0 && config.rate_hz <= 100_000.0) {
            return Err(Error::Input(format!("rate_hz = {} must be in (0, 100000]", config.rate_hz)));
        }
        if !(config.radius.is_finite() && config.radius > 0.0) {
            return Err(Error::Input(format!("radius = {} m must be positive", config.radius)));
        }
        config.probe.validate()?;
        let mut state = match state {
            Some(s) => s,
            None => State::new(&model)?,
        };
        let mut config = config;
        let dt = 1.0 / config.rate_hz;
        // Factor the frozen matrix before the clock starts.
        step_implicit(&model, &mut state, dt, &config.settings)?;
        // §10: a step that costs more than the period would make simulated
        // time crawl behind wall time (a 100 ms step at dt = 1 ms runs the
        // tissue 100x slow). Measure the step; if it does not fit, the loop
        // runs at the rate it can hold (with margin), and says so in its rate.
        let mut costs = [0.0f64; 3];
        for c in costs.iter_mut() {
            let t0 = Instant::now();
            step_implicit(&model, &mut state, dt, &config.settings)?;
            *c = t0.elapsed().as_secs_f64();
        }
        costs.sort_unstable_by(f64::total_cmp);
        if costs[1] > 0.8 * dt {
            config.rate_hz = 1.0 / (1.25 * costs[1]);
            step_implicit(&model, &mut state, 1.0 / config.rate_hz, &config.settings)?;
        }
        state.reset(&model);
        let frame0 = Frame {
            step: 0,
            time: state.time,
            positions: state.positions.iter().map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect(),
            feedback_force: Vec3::zeros(),
            contact: None,
            volume_deviation: 0.0,
            stats: LoopStats::default(),
            error: None,
        };
        let input0 = DeviceInput {
            device: None,
            weights: config.weights,
            radius: config.radius,
            locality: crate::interaction::DEFAULT_LOCALITY,
            reset_generation: 0,
        };
        let (input, input_rx) = triple_buffer(&input0);
        let (frame_tx, output) = triple_buffer(&frame0);
        let running = Arc::new(AtomicBool::new(true));
        let thread = {
            let (model, running) = (model.clone(), running.clone());
            std::thread::Builder::new()
                .name("volspring-realtime".into())
                .spawn(move || run(model, state, config, input_rx, frame_tx, running))
                .map_err(|e| Error::Input(format!("could not start the loop thread: {e}")))?
        };
        Ok(Realtime { input, output, running, thread: Some(thread), model, config })
    }

    /// Sends the device input (never blocks).
    pub fn send(&mut self, input: DeviceInput) {
        self.input.write(input);
    }

    /// The last input sent.
    pub fn last_input(&self) -> &DeviceInput {
        self.input.input_buffer()
    }

    /// The newest frame (never blocks; a consistent copy of one step).
    pub fn latest(&mut self) -> &Frame {
        self.output.read()
    }

    pub fn is_running(&self) -> bool {
        self.running.load(Ordering::Relaxed) && self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    /// Stops the loop and returns its state, exactly as the last step left it.
    pub fn stop(&mut self) -> Option<State> {
        self.running.store(false, Ordering::Relaxed);
        self.thread.take().and_then(|t| t.join().ok())
    }
}

impl Drop for Realtime {
    fn drop(&mut self) {
        self.stop();
    }
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let k = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[k]
}

fn run(
    model: Arc<Model>,
    mut state: State,
    config: RealtimeConfig,
    mut input_rx: Output<DeviceInput>,
    mut frame_tx: Input<Frame>,
    running: Arc<AtomicBool>,
) -> State {
    let n = model.n_nodes();
    let dt = 1.0 / config.rate_hz;
    let period = Duration::from_secs_f64(dt);
    const WINDOW: usize = 1000;
    let mut durations = vec![0.0f64; WINDOW];
    let mut sorted = vec![0.0f64; WINDOW];
    let mut filled = 0usize;
    let mut probe = config.probe.clone_state();
    let mut weights = vec![1.0; n];
    // (point, direction, radius) the weights were last computed for.
    let mut weights_for: Option<(Vec3, Vec3, f64, f64)> = None;
    let mut stats = LoopStats::default();
    let mut reset_seen = 0u64;
    let mut window_start = Instant::now();
    let mut window_steps = 0u64;
    let mut next = Instant::now() + period;
    let mut error: Option<String> = None;
    while running.load(Ordering::Relaxed) {
        let t0 = Instant::now();
        let inp = input_rx.read().clone();
        if inp.reset_generation != reset_seen {
            reset_seen = inp.reset_generation;
            state.reset(&model);
            probe.release_from(&mut state);
        }
        // §9: the virtual coupling sets the contact force for this step.
        let from_update = probe.update(&model, &mut state, inp.device, dt);
        match (inp.weights, probe.contact_force()) {
            (WeightsMode::Runtime, Some((point, force))) if force.norm() > 0.0 => {
                // Recompute (and re-solve the cached rank-one) only when the
                // contact moved by r/20 or the force turned by ~3 degrees.
                let dir = force.normalize();
                let stale = weights_for.is_none_or(|(p, d, r, b)| {
                    (p - point).norm() > 0.05 * inp.radius || d.dot(&dir) < 0.9986 || r != inp.radius || b != inp.locality
                });
                if stale {
                    runtime_weights(&model, &point, &force, inp.radius, inp.locality, &mut weights);
                    // The patch under the tool is the displaced volume: it
                    // takes no penalty (§7.2), the tool already holds it.
                    for &i in probe.contact_nodes() {
                        weights[i] = 0.0;
                    }
                    crate::interaction::normalise_weights(&mut weights);
                    let _ = state.set_weights(&weights);
                    weights_for = Some((point, dir, inp.radius, inp.locality));
                }
            }
            _ => {
                if weights_for.is_some() {
                    weights.iter_mut().for_each(|w| *w = 1.0);
                    let _ = state.set_weights(&weights);
                    weights_for = None;
                }
            }
        }
        if error.is_none() {
            if let Err(e) = step_implicit(&model, &mut state, dt, &config.settings) {
                error = Some(e.to_string());
                state.reset(&model);
            }
        }
        let feedback = probe.feedback(&model, &state, from_update);
        let elapsed = t0.elapsed().as_secs_f64();
        durations[stats.steps as usize % WINDOW] = elapsed;
        filled = (filled + 1).min(WINDOW);
        stats.steps += 1;
        window_steps += 1;
        if elapsed > dt {
            stats.overruns += 1;
        }
        if stats.steps % 100 == 0 {
            sorted[..filled].copy_from_slice(&durations[..filled]);
            sorted[..filled].sort_unstable_by(f64::total_cmp);
            stats.step_median_us = percentile(&sorted[..filled], 0.5) * 1e6;
            stats.step_p99_us = percentile(&sorted[..filled], 0.99) * 1e6;
            stats.step_max_us = sorted[filled - 1] * 1e6;
            let w = window_start.elapsed().as_secs_f64();
            if w >= 0.5 {
                stats.rate_hz = window_steps as f64 / w;
                window_start = Instant::now();
                window_steps = 0;
            }
        }
        {
            let frame = frame_tx.input_buffer_mut();
            frame.step = stats.steps;
            frame.time = state.time;
            for (dst, p) in frame.positions.iter_mut().zip(&state.positions) {
                *dst = [p.x as f32, p.y as f32, p.z as f32];
            }
            frame.feedback_force = feedback;
            frame.contact = probe.contact_point(&state);
            frame.volume_deviation = state.volume / model.rest_volume - 1.0;
            frame.stats = stats;
            if frame.error.is_none() {
                frame.error = error.clone();
            }
        }
        frame_tx.publish();
        // Sleep most of the remaining period, spin the last part.
        let now = Instant::now();
        if next > now {
            let remain = next - now;
            if remain > Duration::from_micros(300) {
                std::thread::sleep(remain - Duration::from_micros(200));
            }
            while Instant::now() < next {
                std::hint::spin_loop();
            }
            next += period;
        } else {
            // Behind: do not try to catch up with a burst of steps.
            next = now + period;
        }
    }
    state
}
