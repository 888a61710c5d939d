"""An example plugin: the policy "largest y first".

    deltasort --plugin examples/maxy.py simulate --policy maxy --events e.csv
    deltasort --plugin examples/maxy.py table2 --strategies FS1 maxy:top_to_bottom

The cost function sees the step's view (item positions at the decision time, the
robot and the slot to fill; ``deltasort_jax.StepView``) and the traced parameters,
and returns one cost per item: the engine picks the available, reachable item of
least cost. Here the cost is -y, so the item nearest the far edge of the belt goes
first (ties: the most downstream item).
"""

import deltasort_jax as ds


def largest_y_first(view: ds.StepView, params: ds.Params):
    return -view.y_mm


ds.register_policy("maxy", largest_y_first, description="largest y first (example plugin)")
