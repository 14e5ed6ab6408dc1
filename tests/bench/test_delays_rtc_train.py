"""`vlash bench delays` runs the training-time RTC methods end to end: tiny rtc_train and
offsets_rtc_train checkpoints (delays_train), then one point of rtc_train and
vlash_rtc_train each (H - Δ execution horizon, like naive / rtc)."""

from vlash.bench import delays, delays_train


def test_rtc_train_methods_run_on_their_checkpoints(tmp_path):
    for variant in ("rtc_train", "offsets_rtc_train"):
        delays_train.train_one(
            "goalie", variant, tmp_path, episodes=8, steps=3, batch_size=16, log_every=0
        )
    policies = delays.PolicyCache(tmp_path)
    for name, variant in (("rtc_train", "rtc_train"), ("vlash_rtc_train", "offsets_rtc_train")):
        m = delays.METHODS[name]
        assert (m.mode, m.variant) == (name, variant)
        assert m.max_execution_horizon(3, delays.HORIZON) == delays.HORIZON - 3
        row = delays.evaluate_point("goalie", name, 2, 2, 4, policies)
        assert row["method"] == name and 0.0 <= row["success_rate"] <= 1.0
        policy, meta = policies.get("goalie", m, delays.Setting())
        assert policy.supports_prefix and meta.rtc_train is not None
        assert meta.rtc_train.state_offset_from_prefix == (variant == "offsets_rtc_train")
