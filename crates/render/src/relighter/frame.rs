//! One frame: the parameters checked, the truncation and frame uniform uploaded, the stages
//! the last frame cannot lend encoded and submitted, and their timestamps read; and the
//! per-stage profile.

use std::time::Instant;

use super::layout::FrameUniform;
use super::wgpu_util::{dispatch, read_mapped, scoped, wait};
use super::{FrameStats, Relighter, STAGES, display_pitch, splat_invocations};
use crate::FrameParams;
use crate::error::RenderError;
use crate::validate::{cost_with_keep, keep_counts_of};

/// Index in [`STAGES`] of the output stage (the display copy, and the tone map when only the
/// exposure or tone map changed).
const OUTPUT_STAGE: usize = 4;

/// The bits of a frame's rotation: a frame with the same key (and environment) reuses `L_g`.
fn rotation_key(params: &FrameParams) -> [u32; 3] {
    [
        params.yaw_deg.to_bits(),
        params.pitch_deg.to_bits(),
        params.roll_deg.to_bits(),
    ]
}

impl Relighter {
    /// Encodes and submits one frame (pass 1 splat + project, pass 2, pass 3 surface +
    /// background, tone map) and waits for it. A frame whose only change is the rotation
    /// uploads one 96-byte uniform.
    pub fn render(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        params: &FrameParams,
    ) -> Result<FrameStats, RenderError> {
        self.alive(device)?;
        let r = self.render_frame(device, queue, params);
        self.or_lost(device, r)
    }

    fn render_frame(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        params: &FrameParams,
    ) -> Result<FrameStats, RenderError> {
        params.check()?;
        if params.accuracy != self.accuracy {
            self.set_truncation(device, queue, params.accuracy)?;
        }
        self.write_frame_uniform(device, queue, params)?;
        let rot_key = rotation_key(params);
        let image_key = (rot_key, params.accuracy.map(f32::to_bits));
        let first = self.first_stage(rot_key, image_key);
        let (index, started) = self.submit_stages(device, queue, first)?;
        wait(device, index)?;
        let wall_ms = started.elapsed().as_secs_f64() * 1e3;
        let pass_ms = self.read_timestamps(device, queue, first)?;
        self.light_key = Some(rot_key);
        self.image_key = Some(image_key);
        let cost_total = self.cost_total;
        let mut stages_run = [false; 5];
        stages_run[first..].fill(true);
        Ok(FrameStats {
            gpu_ms: pass_ms.map(|p| p.0),
            pass_ms: pass_ms.map(|p| p.1),
            wall_ms,
            cost_per_pixel: cost_total as f64 / self.active_pixels.max(1) as f64,
            cost_total,
            bases_used: self.keep.iter().map(|&k| k as u64).sum(),
            stages_run,
        })
    }

    /// Recomputes each block's kept bases `k_i` for `accuracy` and uploads the block table.
    fn set_truncation(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        accuracy: Option<f32>,
    ) -> Result<(), RenderError> {
        self.keep = keep_counts_of(&self.model_blocks, &self.sigma, accuracy);
        self.cost_total = cost_with_keep(&self.model_blocks, self.n_global, &self.keep);
        for (g, &k) in self.gpu_blocks.iter_mut().zip(&self.keep) {
            g.keep = k;
        }
        let bytes = bytemuck::cast_slice(&self.gpu_blocks).to_vec();
        if !bytes.is_empty() {
            scoped(device, "uploading the block table", || {
                self.write(queue, true, &bytes);
                Ok(())
            })?;
        }
        self.accuracy = accuracy;
        Ok(())
    }

    /// Uploads the frame uniform: rotation, sizes, exposure and tone map.
    fn write_frame_uniform(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        params: &FrameParams,
    ) -> Result<(), RenderError> {
        let rot = params.rotation();
        let col = |v: glam::DVec3| [v.x as f32, v.y as f32, v.z as f32, 0.0];
        let uniform = FrameUniform {
            rot: [col(rot.x_axis), col(rot.y_axis), col(rot.z_axis)],
            cube_r: self.cube_r,
            env_r: self.env.r,
            env_texels: self.env.texels,
            n_global: self.n_global,
            lights: self.lights,
            width: self.width,
            height: self.height,
            exposure: crate::tonemap::exposure_scale(params.exposure_ev),
            tonemap: params.tonemap.code(),
            display_pitch: display_pitch(self.width),
            pad: [0; 2],
        };
        scoped(device, "uploading the frame uniform", || {
            self.write(queue, false, bytemuck::bytes_of(&uniform));
            Ok(())
        })
    }

    /// The first stage this frame must run: the output alone when the linear image is the
    /// last frame's, pass 2 on when only `L_g` is, else pass 1.
    fn first_stage(&self, rot_key: [u32; 3], image_key: ([u32; 3], Option<u32>)) -> usize {
        if self.image_key == Some(image_key) {
            OUTPUT_STAGE
        } else if self.light_key == Some(rot_key) {
            1
        } else {
            0
        }
    }

    /// Encodes stages `first..` (with their timestamps where the device has them) and submits
    /// them; returns the submission and when it was submitted.
    fn submit_stages(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        first: usize,
    ) -> Result<(wgpu::SubmissionIndex, Instant), RenderError> {
        scoped(device, "rendering a frame", || {
            let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("frame"),
            });
            if first == 0 {
                enc.clear_buffer(&self.l_energy, 0, None);
            }
            if self.clear_out && first < OUTPUT_STAGE {
                enc.clear_buffer(&self.out, 0, None);
            }
            let ts = self.timestamps.as_ref();
            for stage in first..STAGES.len() {
                self.encode_stage(&mut enc, stage, ts.map(|t| &t.set), first == OUTPUT_STAGE);
            }
            if let Some(t) = ts {
                let n = 2 * (STAGES.len() - first) as u32;
                enc.resolve_query_set(
                    &t.set,
                    2 * first as u32..2 * STAGES.len() as u32,
                    &t.resolve,
                    0,
                );
                enc.copy_buffer_to_buffer(&t.resolve, 0, &t.readback, 0, n as u64 * 8);
            }
            let started = Instant::now();
            Ok((queue.submit([enc.finish()]), started))
        })
    }

    /// The frame's GPU time and each stage's from `first` on (milliseconds), where the device
    /// has timestamps.
    fn read_timestamps(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        first: usize,
    ) -> Result<Option<(f64, [f64; 5])>, RenderError> {
        let Some(t) = &mut self.timestamps else {
            return Ok(None);
        };
        if t.period_ns == 0.0 {
            t.period_ns = queue.get_timestamp_period() as f64;
        }
        let ms = t.period_ns * 1e-6;
        // The stamps of stages first.. (the others did not run this frame).
        let stamps: Vec<u64> =
            read_mapped(device, &t.readback, |b| bytemuck::cast_slice(b).to_vec())?;
        let mut out = [0.0; 5];
        for (i, o) in out.iter_mut().enumerate().skip(first) {
            let k = 2 * (i - first);
            *o = stamps[k + 1].saturating_sub(stamps[k]) as f64 * ms;
        }
        let last = 2 * (STAGES.len() - first) - 1;
        let total = stamps[last].saturating_sub(stamps[0]) as f64 * ms;
        Ok(Some((total, out)))
    }

    /// Records stage `stage` of [`STAGES`] into `enc`, with its timestamp pair in `ts` where
    /// given: a compute pass, or for the output the copy of the display values into the
    /// texture between two passes that hold the timestamps, the first of which runs the tone
    /// map of the whole linear image when `retone` (pass 3 did not run this frame).
    fn encode_stage(
        &self,
        enc: &mut wgpu::CommandEncoder,
        stage: usize,
        ts: Option<&wgpu::QuerySet>,
        retone: bool,
    ) {
        let stamp = |begin: bool, end: bool| wgpu::ComputePassDescriptor {
            label: Some(STAGES[stage]),
            timestamp_writes: ts.map(|set| wgpu::ComputePassTimestampWrites {
                query_set: set,
                beginning_of_pass_write_index: begin.then_some(2 * stage as u32),
                end_of_pass_write_index: end.then_some(2 * stage as u32 + 1),
            }),
        };
        if stage == OUTPUT_STAGE {
            if ts.is_some() || retone {
                let mut pass = enc.begin_compute_pass(&stamp(true, false));
                if retone {
                    pass.set_pipeline(&self.pipelines.tonemap);
                    pass.set_bind_group(0, &self.tonemap_bind, &[]);
                    pass.dispatch_workgroups(self.width.div_ceil(8), self.height.div_ceil(8), 1);
                }
            }
            self.encode_output_copy(enc);
            if ts.is_some() {
                enc.begin_compute_pass(&stamp(false, true));
            }
            return;
        }
        if ts.is_none() && self.stage_is_empty(stage) {
            return;
        }
        let mut pass = enc.begin_compute_pass(&stamp(true, true));
        self.encode_pass(&mut pass, stage);
    }

    /// Whether stage `stage` records no work: the background stage of a model with no pixel
    /// that sees the environment.
    fn stage_is_empty(&self, stage: usize) -> bool {
        stage == 3 && self.env.background_bind.is_none()
    }

    /// Copies the display values into the display texture.
    fn encode_output_copy(&self, enc: &mut wgpu::CommandEncoder) {
        enc.copy_buffer_to_texture(
            wgpu::TexelCopyBufferInfo {
                buffer: &self.display,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(display_pitch(self.width) * 4),
                    rows_per_image: Some(self.height),
                },
            },
            wgpu::TexelCopyTextureInfo {
                texture: &self.texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::Extent3d {
                width: self.width,
                height: self.height,
                depth_or_array_layers: 1,
            },
        );
    }

    /// Records compute stage `stage` (0 to 3) of [`STAGES`] into `pass`.
    fn encode_pass(&self, pass: &mut wgpu::ComputePass<'_>, stage: usize) {
        let max = self.max_groups;
        match stage {
            0 => {
                pass.set_pipeline(&self.pipelines.splat);
                pass.set_bind_group(0, &self.env.splat_bind, &[]);
                dispatch(pass, splat_invocations(self.env.r).div_ceil(64), max);
                pass.set_pipeline(&self.pipelines.normalize);
                pass.set_bind_group(0, &self.normalize_bind, &[]);
                dispatch(pass, self.lights.div_ceil(64), max);
                pass.set_pipeline(&self.pipelines.project);
                pass.set_bind_group(0, &self.project_bind, &[]);
                let groups = if self.project_gather {
                    self.n_global.div_ceil(64)
                } else if self.project_serial {
                    self.n_global.div_ceil(4).div_ceil(8)
                } else {
                    self.n_global.div_ceil(4)
                };
                dispatch(pass, groups, max);
            }
            1 => {
                pass.set_pipeline(&self.pipelines.coeffs);
                for c in &self.w_chunks {
                    pass.set_bind_group(0, &c.bind, &[]);
                    dispatch(pass, c.tiles.div_ceil(self.tiles_per_group), max);
                }
            }
            2 => {
                pass.set_pipeline(&self.pipelines.surface);
                for c in &self.u_chunks {
                    pass.set_bind_group(0, &c.bind, &[]);
                    dispatch(pass, c.tiles.div_ceil(self.tiles_per_group), max);
                }
            }
            3 => {
                if let Some(bg) = &self.env.background_bind {
                    pass.set_pipeline(&self.pipelines.background);
                    pass.set_bind_group(0, bg, &[]);
                    dispatch(pass, self.n_env_pixels.div_ceil(64), max);
                }
            }
            _ => {}
        }
    }

    /// Wall time (submit → done, milliseconds, the minimum over `reps`) of each stage of
    /// [`STAGES`] submitted on its own, after one full frame with `params`. Unlike per-pass
    /// timestamps, this is meaningful on every adapter (lavapipe's timestamps do not bracket
    /// the work of a pass); on a hardware GPU it includes the submission overhead. A stage
    /// that records no work (the background of a model without background pixels) is not
    /// submitted and reads 0.
    pub fn profile_stages(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        params: &FrameParams,
        reps: usize,
    ) -> Result<[f64; 5], RenderError> {
        let start = Instant::now();
        self.profile_stages_with_clock(device, queue, params, reps, &mut || {
            start.elapsed().as_secs_f64() * 1e3
        })
    }

    /// [`profile_stages`](Self::profile_stages) with another clock (milliseconds): the
    /// minimum over `reps` of `clock()` after the stage is done minus `clock()` before its
    /// submission. On a CPU adapter shared with other processes, the process's CPU time
    /// measures the work independently of the load.
    pub fn profile_stages_with_clock(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        params: &FrameParams,
        reps: usize,
        clock: &mut dyn FnMut() -> f64,
    ) -> Result<[f64; 5], RenderError> {
        self.alive(device)?;
        let r = self.profile_stages_inner(device, queue, params, reps, clock);
        self.or_lost(device, r)
    }

    fn profile_stages_inner(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        params: &FrameParams,
        reps: usize,
        clock: &mut dyn FnMut() -> f64,
    ) -> Result<[f64; 5], RenderError> {
        self.render(device, queue, params)?;
        let mut best = [f64::MAX; 5];
        for (stage, b) in best.iter_mut().enumerate() {
            if self.stage_is_empty(stage) {
                // Nothing to submit: the stage costs nothing in a frame.
                *b = 0.0;
                continue;
            }
            for _ in 0..reps.max(1) {
                let (index, started) = scoped(device, "profiling a stage", || {
                    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                        label: Some(STAGES[stage]),
                    });
                    if stage == 0 {
                        enc.clear_buffer(&self.l_energy, 0, None);
                    }
                    self.encode_stage(&mut enc, stage, None, false);
                    let cmd = enc.finish();
                    let started = clock();
                    Ok((queue.submit([cmd]), started))
                })?;
                wait(device, index)?;
                *b = b.min(clock() - started);
            }
        }
        Ok(best)
    }
}
