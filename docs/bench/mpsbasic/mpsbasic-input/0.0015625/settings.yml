dim: 2
particleDistance: 0.0015625
dt: 6.25e-05
endTime: 0.0027187500000000002
outputPeriod: 0.027187500000000003
cflCondition: 0.5
numPhysicalCores: 1
domainMin: [-0.0078125, -0.0078125, 0.0]
domainMax: [1.0093750000000001, 1.2078125000000002, 0.0]
defaultDensity: 1000.0
kinematicViscosity: 1e-06
xyz-input: true
gravity: [0.0, -9.8, 0.0]
surfaceDetection-numberDensity-threshold: 0.97
surfaceDetection-particleDistribution: false
surfaceDetection-particleDistribution-threshold: 1.0
pressureCalculationMethod: Implicit
compressibility: 4.5e-10
relaxationCoefficientForPressure: 0.2
soundSpeed: 17.1
collisionDistanceRatio: 0.5
coefficientOfRestitution: 0.2
radiusRatioForNumberDensity: 2.1
radiusRatioForGradient: 2.1
radiusRatioForLaplacian: 2.1
particlesPath: ./input.prof
outputVtkInBinary: true
