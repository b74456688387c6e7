"""A ParaView script: the paper's Fig. 4 from a run's ``run.pvd`` (``crossdem.paraview``), in pvpython.

    pvpython --force-offscreen-rendering SCRIPT RUN_DIR/run.pvd [--png FILE] [--time T|last] [--size W H]

(Debian's ParaView 5.11 renders through X even off screen: without a display, prefix ``xvfb-run -a``.)

Discs as filled circles (unlit sphere glyphs scaled by their radius, seen from +z) coloured by speed
|velocity|, force chains as tubes of radius proportional to fn (contacts with fn > 0; the largest fn
of the whole series gets ``--tube`` x the smallest disc radius), walls as lines. Without ``--png``
it leaves the pipeline set up (in the GUI: View > Python Shell > Run Script, after opening a run.pvd,
styles the active source). ``crossdem vtk --pvpython-script FILE`` writes this module's text to FILE;
importing the module needs no ParaView (``main`` imports ``paraview.simple``), and nothing of crossdem
is imported when it runs.
"""
import argparse
import sys

PARTS = ("discs", "contacts", "walls")
TUBE = 0.25                    # the largest fn's tube radius / the smallest disc radius


def parse(argv=None):
    ap = argparse.ArgumentParser(description="Fig. 4 of a crossdem run.pvd in ParaView")
    ap.add_argument("pvd", nargs="?", help="RUN_DIR/run.pvd (default: the active source of the GUI)")
    ap.add_argument("--png", help="save the view to this PNG and exit")
    ap.add_argument("--time", default="last", help="time shown: a value in s or 'last' (default) or 'first'")
    ap.add_argument("--size", type=int, nargs=2, default=(900, 1000), metavar=("W", "H"), help="image pixels")
    ap.add_argument("--tube", type=float, default=TUBE, help=f"tube radius of the largest fn / r_min ({TUBE})")
    return ap.parse_args(argv)


def _block(pv, reader, name):
    extract = pv.ExtractBlock(registrationName=name, Input=reader)
    extract.Selectors = [f"/Root/{name}"]
    return pv.MergeBlocks(registrationName=f"{name} (merged)", Input=extract)


def _range(pv, source, association, array, times):
    """(min, max) of ``array`` over every time in ``times``."""
    lo, hi = float("inf"), float("-inf")
    for t in times:
        source.UpdatePipeline(t)
        info = (source.GetCellDataInformation() if association == "CELLS" else source.GetPointDataInformation())
        arr = info.GetArray(array)
        if arr is not None and source.GetDataInformation().GetNumberOfCells() > 0:
            a, b = arr.GetRange(-1 if arr.GetNumberOfComponents() > 1 else 0)
            lo, hi = min(lo, a), max(hi, b)
    return lo, hi


def main(argv=None):
    args = parse(argv)
    from paraview import simple as pv
    reader = pv.PVDReader(registrationName="run.pvd", FileName=args.pvd) if args.pvd else pv.GetActiveSource()
    if reader is None:
        sys.exit("paraview_state: give RUN_DIR/run.pvd (or open one in the GUI first)")
    times = list(reader.TimestepValues) if reader.TimestepValues else [0.0]
    t = times[-1] if args.time == "last" else times[0] if args.time == "first" else float(args.time)
    discs, contacts, walls = (_block(pv, reader, name) for name in PARTS)
    r_min, _ = _range(pv, discs, "POINTS", "radius", times[:1])
    _, fn_max = _range(pv, contacts, "CELLS", "fn", times)
    _, v_max = _range(pv, discs, "POINTS", "velocity", [t])       # the colours: speeds of the time shown

    circles = pv.Glyph(registrationName="discs as circles", Input=discs, GlyphType="Sphere")
    circles.GlyphType.ThetaResolution, circles.GlyphType.PhiResolution = 48, 12   # ParaView 5.11's 2D circle
    circles.OrientationArray = ["POINTS", "No orientation array"]                 # glyph has 8 sides only
    circles.ScaleArray = ["POINTS", "radius"]
    circles.ScaleFactor = 2.0                    # the glyph sphere has diameter 1
    circles.GlyphMode = "All Points"
    circles.GlyphTransform.Scale = [1.0, 1.0, 1e-3]   # flat at z = 0: the chains' tubes show above them

    carrying = pv.Threshold(registrationName="fn > 0", Input=contacts, Scalars=["CELLS", "fn"])
    carrying.LowerThreshold = 1e-300
    carrying.UpperThreshold = 1e300
    on_points = pv.CellDatatoPointData(registrationName="fn on points", Input=carrying)   # one line per pair
    lines = pv.ExtractSurface(registrationName="chains", Input=on_points)                 # of points: exact
    scale = args.tube * r_min / fn_max if fn_max > 0 else 0.0
    radius = pv.Calculator(registrationName="tube radius", Input=lines, AttributeType="Point Data",
                           ResultArrayName="tube_radius", Function=f"fn * {scale!r}")
    tubes = pv.Tube(registrationName="force chains", Input=radius)
    tubes.Scalars = ["POINTS", "tube_radius"]
    tubes.VaryRadius = "By Absolute Scalar"          # the scalar is the radius
    tubes.NumberofSides = 12

    view = pv.GetActiveViewOrCreate("RenderView")
    view.ViewSize = list(args.size)
    view.ViewTime = t
    view.OrientationAxesVisibility = 0
    view.Background = [1.0, 1.0, 1.0]
    if hasattr(view, "UseColorPaletteForBackground"):
        view.UseColorPaletteForBackground = 0
    for source in (reader, discs, contacts, walls):
        pv.Hide(source, view)
    shown = pv.Show(circles, view)
    shown.Ambient, shown.Diffuse, shown.Specular = 1.0, 0.0, 0.0   # unlit: flat discs seen from +z
    pv.ColorBy(shown, ("POINTS", "velocity", "Magnitude"))
    lut = pv.GetColorTransferFunction("velocity")
    lut.ApplyPreset("Viridis (matplotlib)", True)
    lut.RescaleTransferFunction(0.0, v_max if v_max > 0 else 1.0)
    bar = pv.GetScalarBar(lut, view)
    bar.Title, bar.ComponentTitle = "speed", "(m/s)"
    bar.TitleColor = bar.LabelColor = [0.0, 0.0, 0.0]
    shown.SetScalarBarVisibility(view, True)
    chains = pv.Show(tubes, view)
    chains.ColorArrayName = ["POINTS", ""]            # a solid colour
    chains.AmbientColor = chains.DiffuseColor = [0.05, 0.05, 0.05]
    edges = pv.Show(walls, view)
    edges.ColorArrayName = ["CELLS", ""]
    edges.AmbientColor = edges.DiffuseColor = [0.12, 0.35, 0.75]
    edges.LineWidth = 3.0
    clock = pv.Text(registrationName="time")
    clock.Text = f"t = {t:.4g} s, chains: tube radius ~ fn (max {fn_max:.3g} N)"
    label = pv.Show(clock, view)
    label.Color, label.FontSize, label.WindowLocation = [0.0, 0.0, 0.0], 14, "Upper Center"
    view.InteractionMode = "2D"
    view.CameraPosition, view.CameraFocalPoint, view.CameraViewUp = [0, 0, 1], [0, 0, 0], [0, 1, 0]
    pv.ResetCamera(view)
    pv.Render(view)
    if args.png:
        pv.SaveScreenshot(args.png, view, ImageResolution=list(args.size))
        print(f"paraview_state: {args.png} at t = {t:.6g} s")
    return view


def write_script(path):
    """Write this module's text to ``path`` (for ``crossdem vtk --pvpython-script``); returns the path."""
    from importlib.resources import files
    from pathlib import Path

    from reference_dem.fileio import atomic_text
    atomic_text(Path(path), files("crossdem").joinpath("paraview_state.py").read_text())
    return Path(path)


if __name__ == "__main__":
    main()
