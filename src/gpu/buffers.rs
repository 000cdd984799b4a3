//! The per-batch buffers, reused across batches: one table of what each buffer is for
//! ([`Role`]: label, usage, which adapter limit caps it) and one mechanism that grows a
//! buffer to the next power of two when a batch needs more ([`Buffers::ensure`]).

use super::context::{GpuContext, GpuResult, Kind};

/// What a per-batch buffer holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Role {
    /// The submission's tiles (`conegrid.fuse` writes them).
    Work,
    /// The error word and the cell counter.
    Counters,
    /// The [`super::binned::FuseParams`] (uniform).
    Params,
    Beams,
    /// Cone weights and the spread table.
    Tables,
    /// The work items ([`super::binned::FuseItem`]).
    Items,
    /// Mappable copy of counters, timestamps and tiles for the host.
    Readback,
    /// The touched blocks.
    Blocks,
    /// The carry slots of blocks cut into parts, kept from one submission of a batch to
    /// the next.
    Carry,
}

const ROLES: usize = 9;

impl Role {
    fn index(self) -> usize {
        self as usize
    }

    fn label(self) -> &'static str {
        match self {
            Role::Work => "conegrid.work",
            Role::Counters => "conegrid.counters",
            Role::Params => "conegrid.params",
            Role::Beams => "conegrid.beams",
            Role::Tables => "conegrid.tables",
            Role::Items => "conegrid.items",
            Role::Readback => "conegrid.readback",
            Role::Blocks => "conegrid.blocks",
            Role::Carry => "conegrid.carry",
        }
    }

    fn usage(self) -> wgpu::BufferUsages {
        use wgpu::BufferUsages as U;
        match self {
            Role::Work | Role::Counters => U::STORAGE | U::COPY_SRC | U::COPY_DST,
            Role::Carry => U::STORAGE,
            Role::Beams | Role::Tables | Role::Items | Role::Blocks => U::STORAGE | U::COPY_DST,
            Role::Params => U::UNIFORM | U::COPY_DST,
            Role::Readback => U::MAP_READ | U::COPY_DST,
        }
    }

    /// Bound as a storage buffer, so capped by the binding limit (else by the buffer
    /// size limit).
    fn is_storage(self) -> bool {
        !matches!(self, Role::Params | Role::Readback)
    }
}

/// The size to allocate for `needed` bytes (at least 256, rounded up to a power of two,
/// at most `cap`), or `None` if `current` is already large enough; `Err` if `needed`
/// exceeds `cap`.
fn grown_size(current: Option<u64>, needed: u64, cap: u64) -> Result<Option<u64>, u64> {
    let needed = needed.max(256);
    if current.is_some_and(|size| size >= needed) {
        return Ok(None);
    }
    if needed > cap {
        return Err(needed);
    }
    Ok(Some(needed.next_power_of_two().min(cap)))
}

struct Grown {
    buf: wgpu::Buffer,
    size: u64,
}

/// Every per-batch buffer, allocated on first need.
#[derive(Default)]
pub(crate) struct Buffers {
    slots: [Option<Grown>; ROLES],
}

/// Makes `slot` hold a buffer of at least `bytes` (see [`grown_size`]), capped by the
/// binding limit if `storage`, else by the buffer size limit.
fn grow(
    ctx: &GpuContext,
    slot: &mut Option<Grown>,
    (label, usage, storage): (&str, wgpu::BufferUsages, bool),
    bytes: u64,
) -> GpuResult<()> {
    let cap = if storage {
        ctx.limits
            .max_storage_buffer_binding_size
            .min(ctx.limits.max_buffer_size)
    } else {
        ctx.limits.max_buffer_size
    };
    match grown_size(slot.as_ref().map(|g| g.size), bytes, cap) {
        Ok(None) => Ok(()),
        Ok(Some(size)) => {
            // Drop the old buffer first, so both never exist at once.
            *slot = None;
            let buf = ctx.buffer(label, size, usage)?;
            *slot = Some(Grown { buf, size });
            Ok(())
        }
        Err(needed) => Err(ctx.fail(
            Kind::Planning,
            format_args!("{label} needs {needed} bytes, more than the adapter allows ({cap})"),
        )),
    }
}

impl Buffers {
    /// Makes the `role` buffer at least `bytes` long.
    pub fn ensure(&mut self, ctx: &GpuContext, role: Role, bytes: u64) -> GpuResult<()> {
        let kind = (role.label(), role.usage(), role.is_storage());
        grow(ctx, &mut self.slots[role.index()], kind, bytes)
    }

    /// [`Buffers::ensure`] for every `(role, bytes)`.
    pub fn ensure_all(&mut self, ctx: &GpuContext, sizes: &[(Role, u64)]) -> GpuResult<()> {
        sizes
            .iter()
            .try_for_each(|&(role, bytes)| self.ensure(ctx, role, bytes))
    }

    /// The `role` buffer; [`Buffers::ensure`] must have made it.
    pub fn get(&self, role: Role) -> &wgpu::Buffer {
        &self.slots[role.index()]
            .as_ref()
            .unwrap_or_else(|| panic!("{} used before it was allocated", role.label()))
            .buf
    }
}

/// One buffer outside the per-batch table (a stage of its own keeps these), grown by the
/// same rule as [`Buffers::ensure`].
pub(crate) struct GrowableBuffer {
    label: &'static str,
    usage: wgpu::BufferUsages,
    /// Bound as a storage buffer (capped by the binding limit).
    storage: bool,
    grown: Option<Grown>,
}

impl GrowableBuffer {
    /// A buffer not allocated yet.
    pub fn new(label: &'static str, usage: wgpu::BufferUsages, storage: bool) -> Self {
        GrowableBuffer {
            label,
            usage,
            storage,
            grown: None,
        }
    }

    /// Makes the buffer at least `bytes` long; `true` if it was (re)allocated, so its
    /// contents are gone.
    pub fn ensure(&mut self, ctx: &GpuContext, bytes: u64) -> GpuResult<bool> {
        let before = self.grown.as_ref().map(|g| g.size);
        grow(
            ctx,
            &mut self.grown,
            (self.label, self.usage, self.storage),
            bytes,
        )?;
        Ok(self.grown.as_ref().map(|g| g.size) != before)
    }

    /// The buffer; [`GrowableBuffer::ensure`] must have made it.
    pub fn get(&self) -> &wgpu::Buffer {
        &self
            .grown
            .as_ref()
            .unwrap_or_else(|| panic!("{} used before it was allocated", self.label))
            .buf
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buffers_grow_to_powers_of_two_within_the_cap() {
        assert_eq!(grown_size(None, 10, 1 << 20), Ok(Some(256)));
        assert_eq!(grown_size(None, 1000, 1 << 20), Ok(Some(1024)));
        assert_eq!(grown_size(Some(1024), 1000, 1 << 20), Ok(None));
        assert_eq!(grown_size(Some(1024), 1025, 1500), Ok(Some(1500)));
        assert_eq!(grown_size(Some(1024), 2000, 1500), Err(2000));
    }

    #[test]
    fn every_role_has_its_own_label() {
        use Role::*;
        let all = [
            Work, Counters, Params, Beams, Tables, Items, Readback, Blocks, Carry,
        ];
        assert_eq!(all.len(), ROLES);
        for (i, r) in all.iter().enumerate() {
            assert_eq!(r.index(), i);
            assert!(all[..i].iter().all(|o| o.label() != r.label()));
        }
    }
}
