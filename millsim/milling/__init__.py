"""Milling: the cutter meshes (`cutter`), swept solids (`sweep`), the persistent workpiece and its
face grid (`workpiece`, `facegrid`, and the modules the workpiece's cut is made of), the exact
check of a cut on a second thread (`checker`), resource limits (`limits`) and the simulation
loop over a program's moves (`simulation`)."""
