"""robomimic's Lift, Can and Square on robosuite 1.5: env and seed rule (`env`), scripted
experts (`experts`), generated demonstrations in robomimic's HDF5 layout (`generate`),
GPI on the arm (`policy`) and the evaluation runner (`runner`).

Needs the `robomimic` extra and robosuite 1.5.2 (README, "Robomimic")."""
