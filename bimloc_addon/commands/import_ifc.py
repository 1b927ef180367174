"""``import-ifc MODEL.ifc --blend OUT.blend [--report REPORT.json]``: the Blender import, in batch."""

from __future__ import annotations

from ..bim.model import DEFAULT_EXCLUDE


def add_arguments(p):
    p.add_argument("ifc", help="the IFC model")
    p.add_argument("--blend", required=True, help="write the imported scene to this .blend")
    p.add_argument("--report", help="write the import report (counts, failures with reasons) as JSON")
    p.add_argument("--skip", default=",".join(DEFAULT_EXCLUDE),
                   help=f"IFC classes not to import, comma-separated (default: {','.join(DEFAULT_EXCLUDE)})")
    p.add_argument("--storey", action="append", default=[], help="import only this storey (repeatable)")
    p.add_argument("--merge-per-storey", action="store_true", help="one object per storey (large models)")


def run(args, blender) -> int:
    from ..fileio import write_json
    from ..progress import ProgressLine

    skip = [c.strip() for c in args.skip.split(",") if c.strip()]
    report = blender.import_to_blend(args.ifc, args.blend, skip, args.storey, args.merge_per_storey,
                                     progress=ProgressLine())
    if args.report:
        write_json(args.report, report)
    print(f"import-ifc: {report['products_with_body']} products with a body, "
          f"{report['objects_created']} objects, "
          f"{report['meshes']} meshes, {report['materials']} materials, {len(report['failures'])} failed, "
          f"{report['without_body']['count']} without a body -> {args.blend}")
    for fail in report["failures"]:
        print(f"  failed: {fail['guid']} {fail['ifc_class']} {fail['name']!r}: {fail['reason']}")
    return 0
