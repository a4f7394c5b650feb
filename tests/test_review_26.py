"""Issue 26, sections 5 and 6: the estimator contract (repr, set_params) of GPIPolicy
and KNNPolicy, and properties that can fail (interval coverage, set_params rebuilds)."""

import numpy as np
import pytest

from gpi import GPIPolicy


def walk_demos(rng, E=5, T=25, n=3):
    return [np.cumsum(rng.normal(0, 0.1, (T, n)), axis=0) + rng.normal(0, 1, n)
            for _ in range(E)]  # fmt: skip


# -- 5.1 repr shows the parameters as given, valid or not ------------------------------------
@pytest.mark.parametrize(
    "params, shown",
    [(dict(k=0), "k=0"), (dict(beta="x"), "beta='x'"), (dict(lambda2=5), "lambda2=5")],
)
def test_gpi_repr_does_not_validate(params, shown):
    text = repr(GPIPolicy(**params))
    assert text.startswith("GPIPolicy(") and shown in text
