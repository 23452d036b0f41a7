import pytest
import torch

from germ_policy.modules.text_encoder import EMBED_DIM, TextEncoder


def test_sentence_embeddings_are_cached_in_memory_and_on_disk(tmp_path):
    texts = ["Go to the red cube slowly with a trotting gait.",
             "Stop the red ball normally with a pacing gait.",
             "Go to the red cube slowly with a trotting gait."]
    enc = TextEncoder(tmp_path)
    emb = enc.encode(texts)
    assert emb.shape == (3, EMBED_DIM) and emb.dtype == torch.float32
    torch.testing.assert_close(emb.norm(dim=1), torch.ones(3))
    torch.testing.assert_close(emb[0], emb[2])
    assert (emb[0] - emb[1]).abs().max() > 0.05          # different instructions, different vectors
    assert len(list(tmp_path.glob("*.npy"))) == 2        # one file per unique instruction
    fresh = TextEncoder(tmp_path)
    torch.testing.assert_close(fresh.encode(texts[:2]), emb[:2])
    assert not fresh.model_loaded                        # served from disk: no 8 s model load
    model = fresh.load_model()                           # what policy_node does at start-up
    assert fresh.model_loaded and fresh.load_model() is model
    assert len(list(tmp_path.glob("*.npy"))) == 2        # loading encodes nothing
    with pytest.raises(TypeError):
        enc.encode([3])
