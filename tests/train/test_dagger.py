import pytest

from era.errors import InputError
from era.train import dataset
from era.train.config import DatasetConfig
from era.train.dagger import dagger, pretrain_on


def test_a_dagger_round_pretrains_on_its_corrections_and_is_read_back_not_redone(tiny_checkpoint, tiny_dataset,
                                                                                 tmp_path):
    data = tmp_path / "expert.npz"
    dataset.save(tiny_dataset, data)
    ckpt = tiny_checkpoint[1]
    built = []

    def build(sets, out):
        built.append(sets)
        return pretrain_on(sets, out, ckpt.pretrain, progress=False)

    collect = DatasetConfig.paper(episodes=1, seed=5, max_steps=200)
    run = dict(corrections_path=lambda r: tmp_path / f"c{r}.npz", checkpoint_path=lambda r: tmp_path / f"m{r}",
               build=build, workers=1, progress=False, log=lambda m: None)
    first = dagger(tiny_checkpoint[0], [data], 1, collect, **run)
    assert built == [(data, tmp_path / "c1.npz")]
    corrections = dataset.load(tmp_path / "c1.npz")
    assert first[0].pairs == len(corrections) and first[0].checkpoint == tmp_path / "m1"
    # the corrections were flown by the verified start checkpoint, on the collection's seed + 1
    assert corrections.config.teacher == "era" and corrections.config.seed == 6
    assert corrections.config.teacher_checkpoint == str(tiny_checkpoint[0])
    again = dagger(tiny_checkpoint[0], [data], 1, collect, **run)
    assert again == first and len(built) == 1  # read back, not redone


def test_dagger_refuses_no_rounds_and_no_data(tiny_checkpoint, tmp_path):
    run = dict(corrections_path=lambda r: tmp_path / "c.npz", checkpoint_path=lambda r: tmp_path / "m",
               build=lambda sets, out: 0)
    with pytest.raises(InputError, match="rounds"):
        dagger(tiny_checkpoint[0], [tmp_path / "x.npz"], 0, DatasetConfig(), **run)
    with pytest.raises(InputError, match="data"):
        dagger(tiny_checkpoint[0], [], 1, DatasetConfig(), **run)
