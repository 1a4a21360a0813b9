"""SGConfig: defaults, validation errors naming the field, save/load round trip."""

import pytest
from transformers import AutoConfig

import sg_stereo  # noqa: F401  (registers the config)
from sg_stereo import SGConfig


def test_defaults_follow_the_paper():
    c = SGConfig()
    assert (c.sigma, c.sg_lambda, c.d_ext, c.interpolation, c.loss, c.max_disp) == (0.5, 0.5, 16, "bilinear", "sg", 192)
    assert c.num_bins == 56
    assert c.shift0 == -4
    assert SGConfig(d_ext=0).num_bins == 48


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"backbone": "resnet"}, "backbone"),
        ({"loss": "mse"}, "loss"),
        ({"interpolation": "nearest"}, "interpolation"),
        ({"sigma": 0}, "sigma"),
        ({"sigma": -1.0}, "sigma"),
        ({"max_disp": 100}, "max_disp"),
        ({"d_ext": 6}, "d_ext"),
        ({"d_ext": -4}, "d_ext"),
        ({"sg_lambda": -0.1}, "sg_lambda"),
        ({"head_weights": [1.0, 2.0]}, "head_weights"),
        ({"backbone": "psmnet", "d_ext": 4}, "d_ext"),
        ({"backbone": "igev", "d_ext": 8}, "d_ext"),
        ({"train_iters": 0}, "train_iters"),
    ],
)
def test_invalid_values_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SGConfig(**kwargs)


def test_error_lists_allowed_values():
    with pytest.raises(ValueError) as e:
        SGConfig(backbone="resnet")
    for name in ("psmnet", "gwcnet-g", "msnet2d", "msnet3d", "igev"):
        assert name in str(e.value)


def test_round_trip(tmp_path):
    c = SGConfig(backbone="gwcnet-g", sigma=0.7, sg_lambda=0.25, d_ext=8, interpolation="trilinear", loss="ce")
    c.save_pretrained(tmp_path)
    back = SGConfig.from_pretrained(tmp_path)
    auto = AutoConfig.from_pretrained(tmp_path)
    for loaded in (back, auto):
        assert isinstance(loaded, SGConfig)
        for k in ("backbone", "sigma", "sg_lambda", "d_ext", "interpolation", "loss", "head_weights", "max_disp"):
            assert getattr(loaded, k) == getattr(c, k)
