"""The Channel a Client owns (pedcast_client._channel: dial, reconnect, retry, counts) is the one its streams and
sessions hold: a reconnect by any of them moves every later call to the new channel, and the counts are one."""

from __future__ import annotations

import time

from conftest import typical, walkers

import pedcast_client as pc
from pedcast_client._channel import Channel
from pedcast_client._transport import Backoff


def test_streams_and_sessions_hold_the_client_s_channel(client: pc.Client) -> None:
    channel = client.channel
    assert isinstance(channel, Channel)
    assert client.counts is channel.counts and client.stub is channel.stub and client.metadata == channel.metadata == ()
    stream = client.stream(model="linear")
    assert stream.channel is channel and stream.client is client
    stream.close()
    with client.session(model="linear") as session:
        assert session.channel is channel and session.client is client
    client.retry_for, client.timeout = 5.0, 10.0
    assert (channel.retry_for, channel.timeout) == (5.0, 10.0)


def test_a_reconnect_moves_the_client_s_calls_to_the_new_channel(client: pc.Client) -> None:
    old = client.stub
    assert client.channel.reconnect(Backoff(), time.monotonic() + 10.0)
    assert client.stub is not old and client.counts["reconnects"] == 1
    assert client.predict(typical(), model="linear", seed=1).samples.shape[0] > 0
    with client.session(model="linear") as session:
        answers = [session.tick({"a": f}, forecast=True)["a"] for f in walkers(1, 0.0, 3.0)]
    assert answers[-1].kind == "forecast", answers[-1]
    assert client.counts == {"retries": 0, "reconnects": 1, "lost": 0, "duplicates": 0}


def test_a_channel_answers_without_a_client(target: str) -> None:
    channel = Channel(target, retry_for=5.0)
    try:
        assert {m.name for m in channel.unary("ListModels", pc.pb.ListModelsRequest()).models} >= {"linear"}
    finally:
        channel.close()
