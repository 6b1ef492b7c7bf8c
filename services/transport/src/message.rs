//! [`Message`]: what the transport can carry. Every ipc-types message is
//! one: fixed layout (`Pod`), iceoryx2 `ZeroCopySend` with a versioned type
//! name, boundary validation, and a [`FrameHeader`] the transport stamps.

use core::fmt::Debug;

use iceoryx2::prelude::ZeroCopySend;
use ipc_types::{
    Cpm, FrameHeader, FusedList, GnssFixes, GroundTruthFrame, LinkReport, TickDone, TrackList,
    TruthLabels, Validate,
};

/// An ipc-types message: a fixed-layout payload with a header.
pub trait Message: ZeroCopySend + Debug + bytemuck::Pod + Validate + 'static {
    /// Short name for logs and errors.
    const NAME: &'static str;
    /// The header.
    fn header(&self) -> &FrameHeader;
    /// The header, mutable.
    fn header_mut(&mut self) -> &mut FrameHeader;
    /// Bytes from the start of the message up to its first capacity array
    /// (header, counts, scalar fields): what [`crate::Publisher`] zeroes in
    /// a loan. The arrays behind it are read only up to their count, so
    /// the producer writes exactly the entries it uses (docs/transport.md,
    /// "zero-copy").
    const FIXED_BYTES: usize;
    /// Bytes of the prefix that holds everything a reader uses: the fixed
    /// part and the first array up to its count (the whole message for
    /// [`FusedList`], whose second array follows the first's capacity).
    fn used_bytes(&self) -> usize;
    /// Copies what a reader uses of `src` (its [`Message::used_bytes`]
    /// prefix) into `self`: a producer that computed a message in its own
    /// buffer publishes it with one copy of the used part only.
    fn copy_used_from(&mut self, src: &Self) {
        let n = src.used_bytes();
        bytemuck::bytes_of_mut(self)[..n].copy_from_slice(&bytemuck::bytes_of(src)[..n]);
    }
}

macro_rules! impl_message {
    ($($t:ident . $array:ident [$count:ident]),* $(,)?) => {$(
        impl Message for $t {
            const NAME: &'static str = stringify!($t);
            const FIXED_BYTES: usize = core::mem::offset_of!($t, $array);
            fn used_bytes(&self) -> usize {
                let n = (self.$count as usize).min(self.$array.len());
                Self::FIXED_BYTES + n * core::mem::size_of_val(&self.$array[0])
            }
            fn header(&self) -> &FrameHeader {
                &self.header
            }
            fn header_mut(&mut self) -> &mut FrameHeader {
                &mut self.header
            }
        }
    )*};
}

impl_message!(
    GroundTruthFrame.vehicles[count],
    TrackList.tracks[count],
    Cpm.objects[count],
    TruthLabels.truth_ids[count],
    GnssFixes.fixes[count],
    LinkReport.samples[count],
    TickDone.published[count],
);

impl Message for FusedList {
    const NAME: &'static str = "FusedList";
    const FIXED_BYTES: usize = core::mem::offset_of!(FusedList, objects);
    fn header(&self) -> &FrameHeader {
        &self.header
    }
    fn header_mut(&mut self) -> &mut FrameHeader {
        &mut self.header
    }
    fn used_bytes(&self) -> usize {
        core::mem::size_of::<Self>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_bytes_end_before_the_arrays_and_cover_the_header() {
        fn check<T: Message>() {
            assert!(T::FIXED_BYTES >= core::mem::size_of::<FrameHeader>());
            assert!(T::FIXED_BYTES < core::mem::size_of::<T>());
        }
        check::<GroundTruthFrame>();
        check::<TrackList>();
        check::<Cpm>();
        check::<FusedList>();
        check::<TruthLabels>();
        check::<GnssFixes>();
        check::<LinkReport>();
        check::<TickDone>();
        // FusedList: the object array is first, members after it.
        assert_eq!(
            FusedList::FIXED_BYTES,
            core::mem::offset_of!(FusedList, objects)
        );
        assert!(core::mem::offset_of!(FusedList, members) > FusedList::FIXED_BYTES);
    }

    #[test]
    fn copy_used_from_copies_the_header_and_the_counted_entries_only() {
        let mut src: Box<TrackList> = bytemuck::zeroed_box();
        src.header.tick = 7;
        src.host_id = 3;
        src.count = 2;
        for (i, t) in src.tracks.iter_mut().enumerate() {
            t.track_id = i as u32 + 1;
        }
        let mut dst: Box<TrackList> = bytemuck::zeroed_box();
        dst.tracks[2].track_id = 99;
        dst.copy_used_from(&src);
        assert_eq!((dst.header.tick, dst.host_id, dst.count), (7, 3, 2));
        assert_eq!(dst.tracks(), src.tracks());
        assert_eq!(dst.tracks[2].track_id, 99, "beyond the count: untouched");
        let f: Box<FusedList> = bytemuck::zeroed_box();
        assert_eq!(f.used_bytes(), core::mem::size_of::<FusedList>());
    }
}
