"""A picows WebSocket echo in the stream protocol's shape: the transport floor beside the service.

    PYTHONPATH=<dir with picows> python benchmarks/picows_echo.py PORT

The first frame (the hello) gets `{"type": "session"}`; every later frame comes back as an answer frame carrying
the sample's own fields (`{"type":"answer",` + the sample without its opening brace): no estimate, no parsing.
picows is a dependency of the serve extra (the lean stream port, service/api/leanws.py); bench_streaming.py skips
this row where it does not import.
"""

from __future__ import annotations

import asyncio
import sys

from picows import WSFrame, WSListener, WSMsgType, WSTransport, ws_create_server


class Echo(WSListener):  # type: ignore[misc]
    def __init__(self) -> None:
        self.hello = True

    def on_ws_frame(self, transport: WSTransport, frame: WSFrame) -> None:
        if frame.msg_type == WSMsgType.CLOSE:
            transport.send_close(frame.get_close_code(), frame.get_close_message())
            transport.disconnect()
            return
        if frame.msg_type != WSMsgType.TEXT:
            return
        if self.hello:
            self.hello = False
            transport.send(WSMsgType.TEXT, b'{"type":"session"}')
            return
        transport.send(WSMsgType.TEXT, b'{"type":"answer",' + frame.get_payload_as_bytes()[1:])


async def main(port: int) -> None:
    server = await ws_create_server(lambda _request: Echo(), "127.0.0.1", port)
    print(f"picows echo on {port}", flush=True)
    await server.serve_forever()


if __name__ == "__main__":
    asyncio.run(main(int(sys.argv[1])))
