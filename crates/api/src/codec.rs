//! The codec of the generated `clamp.v1` client and server: prost, decoding from one
//! contiguous slice.
//!
//! tonic hands a decoder the whole message, buffered in one `BytesMut`, behind its `DecodeBuf`.
//! prost's stock decoder reads through that `Buf` value by value: every packed double of a
//! `LinkColumns` column is a bounds-checked, non-inlined `advance` on the `BytesMut`
//! (`BytesMut::advance_unchecked` and `merge_repeated` were 8 % of the server's CPU on
//! 1000-link columnar PredictConnectivity, `perf`). Decoding from `&[u8]` instead lets prost's
//! reads inline to loads and a pointer bump. Same messages, same errors (INTERNAL with prost's
//! message, as `tonic_prost::ProstCodec`); encoding is `tonic_prost`'s.

use std::marker::PhantomData;

use prost::Message;
use prost::bytes::Buf;
use tonic::Status;
use tonic::codec::{BufferSettings, Codec, DecodeBuf, Decoder};
use tonic_prost::ProstEncoder;

/// `tonic_prost::ProstCodec` with a slice decoder; named by `build.rs` (`codec_path`).
#[derive(Debug, Clone)]
pub struct SliceCodec<T, U>(PhantomData<(T, U)>);

impl<T, U> Default for SliceCodec<T, U> {
    fn default() -> Self {
        Self(PhantomData)
    }
}

impl<T, U> Codec for SliceCodec<T, U>
where
    T: Message + Send + 'static,
    U: Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = ProstEncoder<T>;
    type Decoder = SliceDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        ProstEncoder::new(BufferSettings::default())
    }

    fn decoder(&mut self) -> Self::Decoder {
        SliceDecoder(PhantomData)
    }
}

/// Decodes a `U` from the message's bytes as one slice.
#[derive(Debug, Clone, Default)]
pub struct SliceDecoder<U>(PhantomData<U>);

impl<U: Message + Default> Decoder for SliceDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        let len = Buf::remaining(buf);
        let chunk = Buf::chunk(buf);
        let decoded = if chunk.len() == len {
            let decoded = U::decode(chunk);
            Buf::advance(buf, len);
            decoded
        } else {
            // Not contiguous (tonic does not do this today): the stock path.
            U::decode(&mut *buf)
        };
        decoded
            .map(Some)
            .map_err(|error| Status::internal(error.to_string()))
    }
}
