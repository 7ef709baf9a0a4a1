"""The two map priors act on the outputs; an all-false mask is the no-prior path exactly."""

import copy

import torch

from hrmapnet.model import example_inputs


def run(model, inputs):
    with torch.no_grad():
        return model(*inputs)


def test_the_priors_change_the_outputs(model):
    base = example_inputs(model.cfg, seed=3, valid_cells=800)
    scores, points = run(model, base)
    # Another local map (BEV feature aggregation).
    other_map = list(base)
    other_map[2] = torch.flip(base[2], dims=[2])
    s2, p2 = run(model, other_map)
    assert (s2 - scores).abs().max() > 1e-6 or (p2 - points).abs().max() > 1e-5
    # Other prior cells (query initialization).
    other_cells = list(base)
    other_cells[3] = torch.roll(base[3], 7, dims=1).clamp(min=0) % 5000
    s3, p3 = run(model, other_cells)
    assert (s3 - scores).abs().max() > 1e-6 or (p3 - points).abs().max() > 1e-5


def test_an_all_false_mask_is_the_no_prior_path_exactly(model):
    inputs = list(example_inputs(model.cfg, seed=4, valid_cells=800))
    inputs[5] = torch.zeros_like(inputs[5])  # every cell masked; positions and labels stay
    with_module = run(model, inputs)
    skipped = copy.deepcopy(model)
    skipped.use_query_init = False
    without = run(skipped, inputs)
    assert torch.equal(with_module[0], without[0])
    assert torch.equal(with_module[1], without[1])
