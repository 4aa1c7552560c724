"""Named refractive indices: dielectric IORs and conductor complex IORs as Mitsuba 3 defines them.

Both tables were read out of Mitsuba 3.9.1 itself in its `scalar_rgb` variant (not typed in from
literature), so a scene that names a material renders with the numbers Mitsuba would use:

    mi.set_variant("scalar_rgb")
    # dielectrics: eta = int_ior / ext_ior with ext_ior = 1 (vacuum)
    float(mi.traverse(mi.load_dict({"type": "dielectric", "int_ior": NAME, "ext_ior": 1.0}))["eta"])
    # conductors: Mitsuba reduces the tabulated spectra to linear sRGB
    p = mi.traverse(mi.load_dict({"type": "conductor", "material": NAME}))
    p["eta.value"], p["k.value"]

The values are Mitsuba's float32 numbers printed exactly. tests/scene/test_scene_xml.py re-derives them
from Mitsuba and compares. Conductors whose RGB reduction Mitsuba had to clamp out of gamut (AlAs,
AlSb, MgO, SiC) and non-absorbing entries (CsI, SnTe, ThF4) are left out on purpose.
"""

from __future__ import annotations

import numpy as np

DIELECTRIC_IOR: dict[str, float] = {
    "vacuum": 1.0,
    "helium": 1.0000360012054443,
    "hydrogen": 1.0001319646835327,
    "air": 1.000277042388916,
    "carbon dioxide": 1.0004500150680542,
    "water": 1.3329999446868896,
    "acetone": 1.3600000143051147,
    "ethanol": 1.3609999418258667,
    "carbon tetrachloride": 1.4609999656677246,
    "glycerol": 1.4729000329971313,
    "benzene": 1.5010000467300415,
    "silicone oil": 1.5204499959945679,
    "bromine": 1.6610000133514404,
    "water ice": 1.309999942779541,
    "fused quartz": 1.4579999446868896,
    "pyrex": 1.4700000286102295,
    "acrylic glass": 1.4900000095367432,
    "polypropylene": 1.4900000095367432,
    "bk7": 1.5046000480651855,
    "sodium chloride": 1.5440000295639038,
    "amber": 1.5499999523162842,
    "pet": 1.5750000476837158,
    "diamond": 2.4189999103546143,
}

# name -> (eta RGB, k RGB). 'none' is Mitsuba's ideal mirror (eta 0, k 1: Fresnel reflectance 1).
CONDUCTOR_IOR: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "none": ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),
    "a-C": ((2.9440457820892334, 2.2271363735198975, 1.968161702156067), (0.8874648809432983, 0.7992985248565674, 0.8152899742126465)),
    "Ag": ((0.15527619421482086, 0.11672795563936234, 0.13838763535022736), (4.828354358673096, 3.122222423553467, 2.1469011306762695)),
    "Al": ((1.6575008630752563, 0.8804047107696533, 0.521244466304779), (9.223811149597168, 6.26950216293335, 4.8370041847229)),
    "Au": ((0.14303597807884216, 0.3753070831298828, 1.4420453310012817), (3.982996940612793, 2.38555645942688, 1.6033592224121094)),
    "Be": ((4.185012340545654, 3.1850292682647705, 2.7840611934661865), (3.835465908050537, 3.010122299194336, 2.8689939975738525)),
    "Cr": ((4.3696675300598145, 2.9165053367614746, 1.6549046039581299), (5.206546783447266, 4.231306076049805, 3.7546987533569336)),
    "Cu": ((0.2010054737329483, 0.9237495064735413, 1.1022154092788696), (3.913262128829956, 2.453045129776001, 2.14208984375)),
    "Cu2O": ((3.5517725944519043, 2.9498696327209473, 2.751875400543213), (0.11420702189207077, 0.19389685988426208, 0.6061338782310486)),
    "CuO": ((3.2475409507751465, 2.447805166244507, 2.210219621658325), (0.5210895538330078, 0.5700307488441467, 0.7221789360046387)),
    "Hg": ((2.3989386558532715, 1.4400279521942139, 0.9095703959465027), (6.327587127685547, 4.371924877166748, 3.4217636585235596)),
    "Ir": ((3.0862998962402344, 2.08219051361084, 1.6179145574569702), (5.592153072357178, 4.0670881271362305, 3.2673120498657227)),
    "K": ((0.06404318660497665, 0.046409767121076584, 0.038184914737939835), (2.1041996479034424, 1.3489400148391724, 0.9131258726119995)),
    "Li": ((0.2657909393310547, 0.19561831653118134, 0.22094862163066864), (3.5401549339294434, 2.3111233711242676, 1.668607234954834)),
    "Mo": ((4.483973979949951, 3.5251307487487793, 2.776310443878174), (4.1114373207092285, 3.4208269119262695, 3.1506073474884033)),
    "Na_palik": ((0.06026935577392578, 0.056140948086977005, 0.061988431960344315), (3.1792733669281006, 2.11249041557312, 1.5790411233901978)),
    "Nb_palik": ((3.420073986053467, 2.790093183517456, 2.395629405975342), (3.441394567489624, 2.737666130065918, 2.5797457695007324)),
    "Ni_palik": ((2.367304563522339, 1.6633731126785278, 1.4670780897140503), (4.498811721801758, 3.0501530170440674, 2.3454391956329346)),
    "Rh": ((2.5857934951782227, 1.8602163791656494, 1.5542633533477783), (6.782260417938232, 4.702987194061279, 3.9760730266571045)),
    "Se": ((4.058311462402344, 2.842935085296631, 2.8208534717559814), (0.75404953956604, 0.6384435296058655, 0.5218075513839722)),
    "Ta": ((2.062721014022827, 2.3929388523101807, 2.6279287338256836), (2.4083597660064697, 1.7414864301681519, 1.9470278024673462)),
    "Te": ((7.390233516693115, 4.482104778289795, 2.637105941772461), (3.2560222148895264, 3.5270588397979736, 3.2920541763305664)),
    "TiN": ((1.6484496593475342, 1.1505160331726074, 1.3798234462738037), (3.368328094482422, 1.943498134613037, 1.1020677089691162)),
    "VN": ((2.8656022548675537, 2.1191890239715576, 1.9400911331176758), (3.0322425365448, 2.0561156272888184, 1.6163063049316406)),
    "W": ((4.370816707611084, 3.300246477127075, 2.9984073638916016), (3.500640630722046, 2.6048738956451416, 2.27323317527771)),
}

# Mitsuba's defaults: dielectrics are BK7 glass in air; a conductor without a material is 'none'.
DEFAULT_INT_IOR = "bk7"
DEFAULT_EXT_IOR = "air"
DEFAULT_PLASTIC_INT_IOR = "polypropylene"  # Mitsuba 3's plastic and roughplastic
DEFAULT_CONDUCTOR = "none"


def dielectric_ior(value) -> float:
    """A number, a numeric string or a Mitsuba IOR name (case-insensitive) -> the IOR.

    Raises ValueError with the known names when the name is unknown or the number is not positive.
    """
    if isinstance(value, str):
        key = value.strip().lower()
        if key in DIELECTRIC_IOR:
            return DIELECTRIC_IOR[key]
        try:
            ior = float(key)
        except ValueError:
            raise ValueError(
                f"unknown IOR name '{value}' (known: {', '.join(sorted(DIELECTRIC_IOR))})"
            ) from None
    elif isinstance(value, bool):
        raise ValueError(f"an IOR must be a number or a name, not {value!r}")
    else:
        ior = float(value)
    if not (np.isfinite(ior) and ior > 0.0):
        raise ValueError(f"an IOR must be a positive finite number, got {ior}")
    return ior


def conductor_ior(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Mitsuba conductor material name (case-sensitive, as Mitsuba) -> (eta RGB, k RGB)."""
    if name not in CONDUCTOR_IOR:
        raise ValueError(f"unknown conductor material '{name}' (known: {', '.join(sorted(CONDUCTOR_IOR))})")
    eta, k = CONDUCTOR_IOR[name]
    return np.array(eta, dtype=np.float64), np.array(k, dtype=np.float64)
