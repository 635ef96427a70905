//! Requests encoded once, before the run: a worker sends the same bytes again instead of
//! cloning and re-encoding its message on every call. A 10,000-link request is ~1.8 MB; its
//! deep clone and prost encoding cost the load generator milliseconds per call, which on a
//! machine it shares with the server showed up in every latency, a refusal's included.
//! Responses are still decoded in full, like any client's.

use std::marker::PhantomData;

use prost::Message;
use prost::bytes::{BufMut, Bytes};
use tonic::Status;
use tonic::codec::{Codec, EncodeBuf, Encoder};

use clamp_api::codec::SliceDecoder;

/// Sends pre-encoded message bytes; decodes a `U` answer.
#[derive(Debug, Clone)]
pub(crate) struct PreEncoded<U>(PhantomData<U>);

impl<U> Default for PreEncoded<U> {
    fn default() -> Self {
        Self(PhantomData)
    }
}

impl<U: Message + Default + Send + 'static> Codec for PreEncoded<U> {
    type Encode = Bytes;
    type Decode = U;
    type Encoder = BytesEncoder;
    type Decoder = SliceDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        BytesEncoder
    }

    fn decoder(&mut self) -> Self::Decoder {
        SliceDecoder::default()
    }
}

/// Writes a message's already-encoded bytes as they are.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct BytesEncoder;

impl Encoder for BytesEncoder {
    type Item = Bytes;
    type Error = Status;

    fn encode(&mut self, item: Bytes, buf: &mut EncodeBuf<'_>) -> Result<(), Status> {
        buf.put_slice(&item);
        Ok(())
    }
}

/// Each message of `pool` encoded once.
pub(crate) fn encode_all<M: Message>(pool: &[M]) -> Vec<Bytes> {
    pool.iter()
        .map(|message| Bytes::from(message.encode_to_vec()))
        .collect()
}
