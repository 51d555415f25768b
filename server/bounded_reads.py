"""A request message must arrive within the read limit, on every method of the server.

grpc reads a unary request's message before the handler runs and bounds that read by nothing
but the call's deadline, which many clients (grpcurl, Kubernetes' probes, hand-written ones)
never send: a call that sends headers and then nothing holds its place under the server's
call cap (``--max-calls``) for as long as its connection lives. graspd's own methods read
their message themselves (server/servicer.py); ``BoundedReadInterceptor`` gives the methods
of the services grpc ships (health's Check and Watch) the same read, by serving them as
request-streaming methods that take the first message, within the limit, as the request.
"""

from __future__ import annotations

import asyncio
import inspect
from collections.abc import AsyncIterator
from typing import TypeVar

import grpc

from graspd.server.errors import DeadlineExceededError, InvalidInputError, MessageRefusedError, status_of

M = TypeVar("M")


async def read_request(requests: AsyncIterator[M], context: grpc.aio.ServicerContext, timeout_s: float) -> M:
    """The call's request message, if it arrives within ``timeout_s``: a call that sends
    headers and then nothing must not be held for ever."""
    try:
        return await asyncio.wait_for(anext(requests), timeout_s)
    except TimeoutError:
        raise DeadlineExceededError(f"request: no message within {timeout_s:g} s of the call's "
                                    "start") from None
    except StopAsyncIteration:
        pass
    # No message: the client ended its side without one, or grpc already ended the call (a
    # message over the size limit, or a client that left mid-upload); grpc tells the two
    # apart only by whether the call still takes a write.
    try:
        await context.send_initial_metadata(())
    except Exception:  # noqa: BLE001 - grpc's ExecuteBatchError: the call is over
        raise ended_before_read(context) from None
    raise InvalidInputError("request: the call carried no request message")


def ended_before_read(context: grpc.aio.ServicerContext) -> Exception:
    """Why grpc ended a call before its message was read: the deadline, or else a message
    over the size limit or a client that left, which grpc tells no handler apart. grpc either
    ends the message stream (``read_request``) or cancels the handler while it waits."""
    remaining = context.time_remaining()
    if remaining is not None and remaining <= 0:
        return DeadlineExceededError("request: the deadline passed before the message arrived")
    return MessageRefusedError("request: ended by grpc before it was read (larger than the "
                               "message limit, or the client left)")


class BoundedReadInterceptor(grpc.aio.ServerInterceptor):
    """Serves each single-request method as a request-streaming one that waits at most
    ``timeout_s`` for its message; the wire format is the same, so no client can tell."""

    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s

    async def intercept_service(self, continuation, handler_call_details):
        handler = await continuation(handler_call_details)
        if handler is None or handler.request_streaming:
            return handler
        rpc = handler_call_details.method.rsplit("/", 1)[-1]
        timeout_s = self.timeout_s

        async def request_of(requests: AsyncIterator, context: grpc.aio.ServicerContext):
            try:
                return await read_request(requests, context, timeout_s)
            except Exception as err:  # noqa: BLE001 - read_request's refusals, each with its status
                await context.abort(*status_of(err, rpc))

        codecs = (handler.request_deserializer, handler.response_serializer)
        if handler.unary_unary is not None:
            unary = handler.unary_unary

            async def one_reply(requests: AsyncIterator, context: grpc.aio.ServicerContext):
                return await unary(await request_of(requests, context), context)

            return grpc.stream_unary_rpc_method_handler(one_reply, *codecs)
        streaming = handler.unary_stream
        if inspect.isasyncgenfunction(streaming):  # replies yielded: yield them on
            async def replies(requests: AsyncIterator, context: grpc.aio.ServicerContext):
                async for reply in streaming(await request_of(requests, context), context):
                    yield reply
        else:  # replies written with context.write (grpc_health's Watch): grpc forbids mixing the two
            async def replies(requests: AsyncIterator, context: grpc.aio.ServicerContext):
                await streaming(await request_of(requests, context), context)
        return grpc.stream_stream_rpc_method_handler(replies, *codecs)
